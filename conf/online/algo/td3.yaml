# @package _global_
# TD3 (Fujimoto et al. 2018) through TorchRL's TD3Loss (torchrl_atq/recipes/algorithms/td3.py). Settings: the
# author implementation's (github.com/sfujim/TD3): exploration noise 0.1 x max action, target-policy noise
# 0.2 clipped at 0.5, the actor and the targets every 2nd update, lr 3e-4 for both, batch 256, tau 0.005,
# 256 x 256 ReLU, 25k random frames: the recipe's own optim / network / collector defaults. No estimator:
# the actor is deterministic. Deviation: the target noise is in action units (TorchRL's TD3Loss; the author
# scales it by the max action, the same on every task but Humanoid / HumanoidStandup, whose bound is 0.4).
defaults:
  - override /estimator: sac
run_label: td3
algo:
  name: td3
  exploration_noise: 0.1   # std of the collection noise, in half-ranges of the action bounds
  policy_noise: 0.2        # std of the target-policy smoothing noise
  noise_clip: 0.5
