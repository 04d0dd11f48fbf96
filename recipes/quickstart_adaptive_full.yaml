# The full-grid twin of recipes/quickstart_adaptive.yaml: the same cells, every α trained
# to the end and evaluated with every trial (the reference the adaptive plan is judged by).
#
#   cotrainctl run recipes/quickstart_adaptive_full.yaml
name: quickstart_adaptive_full
description: The full-grid twin of quickstart_adaptive (same cells, every α, every trial).
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 300, batch_size: 32, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: 4, shard_size: 4}
  sim: {env: sim, expert: planner, demos: 100, shard_size: 100}
  test: {demos: 5}
sweep:
  alpha: [0, natural, 0.5, 0.75, 1]
  seed: [0, 1]
eval: {env: target, trials: 12, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
