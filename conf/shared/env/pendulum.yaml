# Pendulum-v1 (Gymnasium classic control; the quickstart task, not in the paper). Episodes are
# 200 steps; each step costs theta^2 + 0.1 thetadot^2 + 0.001 u^2, so returns are negative: about
# -1200 to -1600 for a random policy, about -150 for a policy that swings up and balances from
# every start. solved_return -200 is the mean over eval.episodes deterministic episodes.
# Base level: the paper's eq. 11 keeps b = M-1 for every negative return, so it is applied to
# R - return_reference (BaseLevelScheduler's R_ref). With R_ref = -1600 and beta = 0.0007 (this project's),
# b = floor(3 exp(-0.0007 (R + 1600)) + 1/2) is 3 for R < -1340, 2 up to R = -610 and 1 from there
# to R = 960 (never 0: Pendulum's returns are <= 0), so b visibly moves from M-1 to 1 as the
# return rises from about -1500 to -200. M=4: at most 16 points per actor update (CPU).
name: Pendulum-v1
beta: 0.0007
max_level: 4
return_reference: -1600.0
solved_return: -200
