# Learning check with the workspace normalizer: recipes/checks/state_learning.yaml with
# `train.normalizer: workspace` (min/max fixed by the sim scenario's table and the angle range
# instead of fitted on the 500 demos), to run beside it and compare. The datasets are the
# check's (same task ids): in the check's store only the training and the evaluation run.
#
# Pass: ≥ 80 % success over 50 trials, as the check, and within 2 SE of the check's own rate;
# action_mse (m²) within its SE of the check's.
#
#   cotrainctl run recipes/checks/state_learning_workspace.yaml    then    cotrainctl report check-state-workspace
name: check-state-workspace
description: The state learning check with the workspace normalizer.
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 6000, batch_size: 128, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu,
        normalizer: workspace}
datasets:
  target: {env: sim, expert: planner, demos: 500, shard_size: 125}
  test: {demos: 10}
sweep:
  alpha: [1]
eval: {env: sim, trials: 50, checkpoints: latest, prune: none, n_envs: 1}
