# Adaptive two-level MC (eq. 12): ATQ's weights on iid normals (Fig. 4a ablation).
kind: atq_mc
max_level: ${env.max_level}
beta: ${env.beta}
return_reference: ${oc.select:env.return_reference,0.0}  # R_ref: eq. 11 on R - R_ref; 0 (the paper) unless the env sets one
base_level: adaptive   # or a fixed integer 0 <= b < max_level
scramble: owen         # owen (Theorem 1), lms, shift, none
level_decay: 1.0       # 1: the law of xi of eq. 10
