# What made the pixel check learn: its choices switched off one at a time, on the pixel check's
# data (300 planner demos in sim, 64 px) at a shorter schedule (2,500 steps; the check trains
# 10,000), each policy evaluated in sim over the same 50 trials.
#
# Rows (zipped: one cell each): the check's configuration at training seeds 0 and 1; without
# the auxiliary slider-pose loss at seeds 0 and 1; with the paper's random crops (56 of 64 px,
# centre crop in evaluation) at seed 0. Results: docs/policy.md, "A pixel policy on a CPU".
#
#   cotrainctl run recipes/checks/pixel_ablation.yaml    then    cotrainctl report check-pixels-ablation
name: check-pixels-ablation
description: The pixel check's choices switched off one at a time, at 2,500 steps.
policy: {preset: tiny, encoder: convnet, image_size: 64, crop_size: 64, down_dims: [32, 64, 128],
         slider_aux_weight: 1.0}
train: {steps: 2500, batch_size: 128, lr: 1.0e-3, warmup_steps: 200, checkpoints: 1,
        device: cpu}
datasets:
  target: {env: sim, expert: planner, demos: 300, shard_size: 75}
  test: {demos: 10}
sweep:
  alpha: [1]
  zip:
    - policy.slider_aux_weight: [1.0, 1.0, 0.0, 0.0, 1.0]
      policy.crop_size: [64, 64, 64, 64, 56]
      train.seed: [0, 1, 0, 1, 0]
eval: {env: sim, trials: 50, checkpoints: latest, prune: none, n_envs: 1, device: cpu}
