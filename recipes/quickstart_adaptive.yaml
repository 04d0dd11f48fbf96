# The quickstart study planned adaptively (docs/adaptive.md), over two training seeds: every
# cotrained α of a cell trains to 30 % of the steps, the better half by offline action MSE
# (and the α = 1 baseline) train on, and each cell's evaluation stops an α once it is unlikely
# to be the cell's best. recipes/quickstart_adaptive_full.yaml is the same study as a full
# grid; run both in one store and compare their reports (docs/adaptive.md gives the figures).
#
#   cotrainctl run recipes/quickstart_adaptive.yaml    then    cotrainctl report quickstart_adaptive
name: quickstart_adaptive
description: The quickstart grid, two seeds, with successive halving over α and Bayesian stopping.
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 3000, batch_size: 64, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: 4, shard_size: 4}
  sim: {env: sim, expert: planner, demos: [25, 100, 400], shard_size: 100}
  test: {demos: 5}
sweep:
  alpha: [natural, 0.5, 1]
  seed: [0, 1]
  adaptive:
    rungs: [0.3]
    keep: eta
    eta: 2
    signal: action_mse
    stop: {threshold: 0.02, rounds: [8, 8, 8]}
# one |D_T|: no power law to fit (so sweep.adaptive.protect leaves the natural α ranked)
report: {power_laws: []}
eval: {env: target, trials: 24, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
