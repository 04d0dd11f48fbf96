# recipes/cpu_alpha_full.yaml planned adaptively (docs/adaptive.md): in each (|D_T|, |D_S|,
# seed) family the four ranked α (0.1, 0.25, 0.5, 0.75) train to 30 % of the steps and the
# better half by offline action MSE trains on; the natural α (protected: the power laws are fit
# on it) and α = 1 train to the end as one task each, the full grid's own; the evaluation runs
# in three rounds of 8 trials, and the sequential rule (error 0.05 per cell) stops an α once its
# comparison with the cell's best is decided against it or can no longer be decided by the
# cap. Run both in one store and compare (docs/adaptive.md, "Measured on real policies").
#
#   cotrainctl run recipes/cpu_alpha_adaptive.yaml    then    cotrainctl report cpu_alpha_adaptive
name: cpu_alpha_adaptive
description: Six α at |D_T| 2, 8 x |D_S| 25, 400, two seeds, successive halving and sequential stops.
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 3000, batch_size: 64, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: [2, 8], shard_size: 4}
  sim: {env: sim, expert: planner, demos: [25, 400], shard_size: 100}
  test: {demos: 5}
sweep:
  alpha: [natural, 0.1, 0.25, 0.5, 0.75, 1]
  seed: [0, 1]
  only_if:
    - {axis: alpha, value: 1, when: {sim_demos: [25]}}
  adaptive:
    rungs: [0.3]
    keep: eta
    eta: 2
    signal: action_mse
    stop: {rule: sequential, error: 0.05, rounds: [8, 8, 8]}
eval: {env: target, trials: 24, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
