# Plain MC: the mean over 2^base_level iid normals shared by the batch.
kind: mc
max_level: ${env.max_level}
beta: ${env.beta}
base_level: 8
scramble: owen
level_decay: 1.0
