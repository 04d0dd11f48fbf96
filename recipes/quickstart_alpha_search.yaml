# Quickstart α search: instead of an α grid, an Optuna TPE study picks α for one cell of the
# quickstart study (4 target demos, 100 sim demos), on a 2-core laptop in about 20 minutes.
#
# The search reuses the cell's α = 0 and α = 1 policies (the very tasks an α grid trains: a
# grid recipe on the same store shares them) and tells their evaluations to the study as fixed
# trials; then it asks 2 batches of 2 α values, each batch trained and evaluated as parallel
# tasks. The study lives in the store's database (on SQLite: store/cotrain.optuna.db); the
# report's "α search" section shows the trials and the searched optimum.
#
#   cotrainctl run recipes/quickstart_alpha_search.yaml   then   cotrainctl report quickstart_alpha_search
name: quickstart_alpha_search
description: Which α does an Optuna search pick for 4 target and 100 sim demos?
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 2000, batch_size: 64, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: 4, shard_size: 4}
  sim: {env: sim, expert: planner, demos: 100, shard_size: 50}
  test: {demos: 5}
sweep:
  alpha: {search: optuna, trials: 4, parallel: 2, seed: 0}
eval: {env: target, trials: 16, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
