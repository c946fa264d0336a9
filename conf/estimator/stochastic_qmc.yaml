# Stochastic level only (Fig. 4b ablation): eq. 9 with the base level fixed at 0.
kind: stochastic_qmc
max_level: ${env.max_level}
beta: ${env.beta}
base_level: 0
scramble: owen
level_decay: 1.0
