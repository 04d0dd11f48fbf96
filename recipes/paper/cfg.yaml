# Reproduces: Section VII-A "Classifier-free guidance ablation" (Fig. 13): amplifying the
# sim2target gap with guidance weight w. One CFG policy per α serves every w (the weight is an
# evaluation option), so w adds evaluations, not trainings.
#
# Cost: 3 policies × 60k steps (180k steps), 3 × 5 weights × 200 = 3,000 trials.
name: cfg
description: CFG policies evaluated at guidance weights w ∈ {0, 0.25, 0.5, 1, 2}.
policy: {preset: paper, strategy: cfg, cfg_drop_prob: 0.1}
train: {steps: 60000, batch_size: 128, lr: 2.0e-4, checkpoints: 4}
datasets:
  target: {env: target, expert: teleop, demos: 50, shard_size: 50}
  sim: {env: sim, expert: planner, demos: 2000, shard_size: 50}
  test: {demos: 20}
sweep:
  alpha: [natural, 0.25, 0.5]
  cfg_weight: [0, 0.25, 0.5, 1, 2]
eval: {env: target, trials: 200, time_limit_s: 75, prune: bayesian}
