# Plain randomized QMC (Arnold et al.): the mean over 2^base_level Sobol' normals shared by the batch.
# base_level 8 = the paper's 256 points (Fig. 4c); 0 <= base_level <= max_level (2^M points: the I_{2^M} ATQ is unbiased for).
kind: qmc
max_level: ${env.max_level}
beta: ${env.beta}
return_reference: ${oc.select:env.return_reference,0.0}  # R_ref: eq. 11 on R - R_ref; 0 (the paper) unless the env sets one
base_level: 8
scramble: owen
level_decay: 1.0
