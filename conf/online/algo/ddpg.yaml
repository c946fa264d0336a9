# @package _global_
# DDPG through TorchRL's DDPGLoss (torchrl_atq/recipes/algorithms/ddpg.py), as "OurDDPG" of Fujimoto et al. 2018
# (github.com/sfujim/TD3): target actor and critic, tau 0.005, lr 3e-4, batch 256, 256 x 256 ReLU, Gaussian
# exploration 0.1 x max action, 25k random frames: the recipe's defaults. algo.exploration=ou: the original
# paper's Ornstein-Uhlenbeck noise (theta 0.15, sigma 0.2). No estimator: the actor is deterministic.
defaults:
  - override /estimator: sac
run_label: ddpg
algo:
  name: ddpg
  exploration: gaussian    # gaussian | ou
  exploration_noise: 0.1   # gaussian: std in half-ranges of the action bounds
  ou_theta: 0.15           # ou: mean reversion
  ou_sigma: 0.2            # ou: noise scale
