# Plain MC: the mean over 2^base_level iid normals shared by the batch.
kind: mc
max_level: ${env.max_level}
beta: ${env.beta}
return_reference: ${oc.select:env.return_reference,0.0}  # R_ref: eq. 11 on R - R_ref; 0 (the paper) unless the env sets one
base_level: 8
scramble: owen
level_decay: 1.0
