# Ant-v5, Table 2 of the paper: beta=0.0002, M=10.
name: Ant-v5
beta: 0.0002          # eq. 11: b = min(M-1, floor((M-1) exp(-beta R) + 1/2))
max_level: 10     # M: at most 2^M points per actor update
solved_return: null
