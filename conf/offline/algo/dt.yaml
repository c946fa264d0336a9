# @package _global_
# Decision Transformer (Chen et al. 2021) through TorchRL's DTActor (a GPT-2 built from its config; no
# pretrained weights) and DTLoss (L2 to the dataset's actions), trained on trajectory segments of the
# same dataset (torchrl_atq/recipes/algorithms/dt.py). Sizes and settings: TorchRL's
# sota-implementations/decision_transformer/dt_config.yaml (3 layers, 1 head, 128 units, inner 512,
# dropout 0.1, context 20, lr 1e-4, Adam with weight decay 5e-4, 10k warm-up steps, gradients clipped
# at 0.25, batch 64, returns-to-go x 0.001); CORL's dt.py is the same but for AdamW with decay 1e-4.
# Deviations from TorchRL's script:
#   - no state normalization (every algorithm of the recipe sees the same states; TorchRL and CORL
#     normalize them for DT);
#   - segments end at a transition drawn uniformly (episodes in proportion to their length, as CORL's
#     sampler) and are zero-padded and masked before the episode start (TorchRL crops within a
#     trajectory, CORL pads after its end); the evaluation context is padded the same way;
#   - the evaluation sees the whole context of 20 steps (TorchRL masks all but the last 5; CORL and
#     the DT paper use the whole context);
#   - the target return: null means target_return_factor x the best episode return of the loaded
#     data (TorchRL's 6000 and CORL's 6000 / 12000 are fixed HalfCheetah numbers; 1.2 x the best
#     return sits just above the data as theirs do on D4RL's HalfCheetah files); a number sets it;
#   - the output squashed by a tanh onto the action bounds (TorchRL's TanhDelta: the same function);
#   - the recipe's budget (optim.num_updates; TorchRL: 55k, CORL: 100k).
# The recipe's optim.batch_size / actor_lr / critic_lr / alpha_lr / weight_decay / max_grad_norm and
# network.* are not used: DT's are the algo.* below, so an experiment preset that sets those (e.g. the
# CPU studies' batch 256 and 2 x 64 networks) leaves DT at its own sizes; optim.num_updates, eval.* and
# the dataset are the preset's. No estimator: DT has no critic and no SAC actor term.
defaults:
  - override /estimator: sac
algo:
  name: dt
  context: 20                # steps per segment and in the evaluation context (TorchRL stacked_frames)
  n_embd: 128
  n_layer: 3
  n_head: 1
  n_inner: 512
  activation: relu
  n_positions: 1024          # GPT-2's position table (3 tokens per step: >= 3 x context)
  dropout: 0.1               # residual and attention dropout (GPT-2's embedding dropout is 0.1 too)
  lr: 1.0e-4
  weight_decay: 5.0e-4       # Adam's (L2) weight decay, as TorchRL's DT script
  warmup_steps: 10_000       # linear lr warm-up: update i at lr x min((i + 1) / warmup_steps, 1)
  grad_clip: 0.25            # gradient-norm clip (null: none)
  reward_scale: 0.001        # returns-to-go x this, in training and evaluation
  target_return: null        # the evaluation's target return; null: target_return_factor x the data's best
  target_return_factor: 1.2
  batch_size: 64             # segments per update (TorchRL and CORL: 64); optim.batch_size is not used
