# Reproduces: Section VII-A "Classifier-free guidance ablation" (Fig. 13): amplifying the
# sim2target gap with guidance weight w, against vanilla cotraining at the same cells. One CFG
# policy per α serves every w (the weight is an evaluation option), so w adds evaluations, not
# trainings; w = 0 is regular sampling with the one-hot domain code. The vanilla arm is the
# baseline the paper compares CFG with (no domain code, no guidance): its policies are
# sim_sim_scaling.yaml's at these cells (same training, same task ids).
#
# Cost: 3 CFG + 3 vanilla policies × 60k steps (360k steps; the vanilla ones are free in a store
# that ran sim_sim_scaling.yaml), 3 × (5 weights + vanilla) × 200 = 3,600 trials.
name: cfg
description: CFG policies evaluated at guidance weights w ∈ {0, 0.25, 0.5, 1, 2}, and vanilla.
policy: {preset: paper, cfg_drop_prob: 0.1}
train: {steps: 60000, batch_size: 128, lr: 2.0e-4, checkpoints: 4, device: cuda}
datasets:
  target: {env: target, expert: teleop, demos: 50, shard_size: 50}
  sim: {env: sim, expert: planner, demos: 2000, shard_size: 50}
  test: {demos: 20}
sweep:
  alpha: [natural, 0.25, 0.5]
  zip:
    # CFG at each guidance weight, then the vanilla arm
    - - {strategy: cfg, cfg_weight: 0}
      - {strategy: cfg, cfg_weight: 0.25}
      - {strategy: cfg, cfg_weight: 0.5}
      - {strategy: cfg, cfg_weight: 1}
      - {strategy: cfg, cfg_weight: 2}
      - {strategy: vanilla}
eval: {env: target, trials: 200, time_limit_s: 75, prune: bayesian, device: cuda}
