# InvertedPendulum-v5 (quickstart; not in the paper). Reward 1 per step, 0 on the terminating
# step; episodes are truncated at 1000 steps, so 1000 is the best return ("solved").
# beta and M are this project's choice (not the paper's): M=4 keeps the actor term at <= 16 points (CPU); beta=0.002 moves b from
# M-1=3 at return 0 down to 0 at return ~900 (eq. 11).
name: InvertedPendulum-v5
beta: 0.002
max_level: 4
solved_return: 1000
