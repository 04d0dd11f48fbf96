# Pixel quickstart: does cotraining help a pixel policy, at the scale a 2-core CPU affords?
# (111 min measured on 2 cores loaded by other work; docs/quickstart.md has the figures.)
#
# The policy is the pixel learning check's (recipes/checks/pixel_learning.yaml, which reaches
# 96 % in sim): both cameras at 64 px, pusher pose and goal, the CPU-sized convnet encoder and
# the slider-pose auxiliary loss (training only; the slider pose is never an input). Target
# demos come from the planner on the target simulation (Drake MultibodyPlant physics, warm
# lights and shadows); sim demos from the same planner on the quasi-static model (white light).
# The visual and physics gaps of the paper are there; its action gap (human teleop vs planner)
# is left out — set `datasets.target.expert=operator` for it. Each α trains with two seeds and
# is evaluated on 48 target trials per policy, so the report's claim a (cotraining beats
# target-only) is decided, or called undecided, from 96 pooled trials per α.
#
#   cotrainctl run recipes/quickstart_pixels.yaml    then    cotrainctl report quickstart-pixels
name: quickstart-pixels
description: Does cotraining with 300 sim demos help a pixel policy trained on 10 target demos?
policy: {preset: tiny, encoder: convnet, image_size: 64, crop_size: 64, down_dims: [32, 64, 128],
         slider_aux_weight: 1.0}
train: {steps: 6000, batch_size: 128, lr: 1.0e-3, warmup_steps: 200, checkpoints: 1,
        device: cpu}
datasets:
  target: {env: target, expert: planner, demos: 10, shard_size: 10}
  sim: {env: sim, expert: planner, demos: 300, shard_size: 75}
  test: {demos: 5}
sweep:
  alpha: [natural, 0.5, 1]
  seed: [0, 1]
# one |D_T| and one |D_S|: no power law to fit
report: {power_laws: []}
eval: {env: target, trials: 48, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
