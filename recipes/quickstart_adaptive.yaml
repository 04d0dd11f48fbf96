# The quickstart study planned adaptively (docs/adaptive.md): every α of a seed's cell trains
# to 30 % of the steps, the better half of the cotrained α by offline action MSE (and α = 0
# and 1) train on, and each cell's evaluation stops an α once it is unlikely to be the best.
# recipes/quickstart_adaptive_full.yaml is the same study as a full grid. Sized to run next to
# its twin on a shared 2-core machine (about 35 minutes for both): 300 steps are too few for a
# policy to succeed, so raise train.steps (the quickstart uses 3000) for an answer.
#
#   cotrainctl run recipes/quickstart_adaptive.yaml    then    cotrainctl report quickstart_adaptive
name: quickstart_adaptive
description: The quickstart grid with successive halving over α and Bayesian stopping.
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 300, batch_size: 32, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: 4, shard_size: 4}
  sim: {env: sim, expert: planner, demos: 100, shard_size: 100}
  test: {demos: 5}
sweep:
  alpha: [0, natural, 0.5, 0.75, 1]
  seed: [0, 1]
  adaptive:
    rungs: [0.3]
    keep: eta
    eta: 2
    signal: action_mse
    stop: {threshold: 0.02, rounds: [4, 4, 4]}
eval: {env: target, trials: 12, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
