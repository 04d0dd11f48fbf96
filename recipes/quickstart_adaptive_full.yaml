# The full-grid twin of recipes/quickstart_adaptive.yaml: the quickstart's cells over two
# training seeds, every α trained to the end and evaluated with every trial (the reference the
# adaptive plan is judged by). Every task of the quickstart is one of its own; the quickstart trains
# α = 1 once per seed, the twin once per cell.
#
#   cotrainctl run recipes/quickstart_adaptive_full.yaml
name: quickstart_adaptive_full
description: The full-grid twin of quickstart_adaptive (same cells, every α, every trial).
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 3000, batch_size: 64, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: 4, shard_size: 4}
  sim: {env: sim, expert: planner, demos: [25, 100, 400], shard_size: 100}
  test: {demos: 5}
sweep:
  alpha: [natural, 0.5, 1]
  seed: [0, 1]
# one |D_T|: no power law to fit (so sweep.adaptive.protect leaves the natural α ranked)
report: {power_laws: []}
eval: {env: target, trials: 24, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
