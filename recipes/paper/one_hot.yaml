# Reproduces: the one-hot domain-encoding comparison of Section VI-A (sim-and-real
# discernibility): vanilla cotraining vs a 2-dim domain code in the conditioning (target code
# at inference).
#
# Cost: 2 strategies × 2 × 2 × 3 α = 24 policies × 60k steps (1.4 M steps), 24 × 200 trials.
name: one-hot
description: Vanilla vs one-hot domain conditioning.
policy: {preset: paper}
train: {steps: 60000, batch_size: 128, lr: 2.0e-4, checkpoints: 4}
datasets:
  target: {env: target, expert: teleop, demos: [10, 50], shard_size: 50}
  sim: {env: sim, expert: planner, demos: [500, 2000], shard_size: 50}
  test: {demos: 20}
sweep:
  alpha: [natural, 0.25, 0.5]
  strategy: [vanilla, one_hot]
eval: {env: target, trials: 200, time_limit_s: 75, prune: bayesian}
