# Learning check (pixels): the state check's question from camera images. Planner demos in the
# sim scenario → a pixel diffusion policy (both cameras + pusher pose; the slider pose is never
# observed) → evaluated in the same scenario with the paper's success criteria at every
# checkpoint, so the report and the bench show the success curve against training steps.
#
# Sized for a 2-core CPU (docs/policy.md, "A pixel policy on a CPU"): the CPU-sized convnet
# encoder at 64 px without crops, a small U-Net, and an auxiliary loss that regresses the
# slider pose from the image features during training only.
#
#   python bench/bench_learning_check.py --recipe recipes/checks/pixel_learning.yaml
#   python bench/bench_learning_check.py --recipe recipes/checks/pixel_learning.yaml \
#       train.device=cuda eval.device=cuda                     # on a GPU machine
name: check-pixels
description: CPU-sized pixel policy trained on planner demos in sim, evaluated in sim per checkpoint.
policy: {preset: tiny, encoder: convnet, image_size: 64, crop_size: 64, down_dims: [32, 64, 128],
         slider_aux_weight: 1.0}
train: {steps: 8000, batch_size: 128, lr: 1.0e-3, warmup_steps: 200, checkpoints: 4,
        device: cpu}
datasets:
  target: {env: sim, expert: planner, demos: 300, shard_size: 75}
  test: {demos: 10}
sweep:
  alpha: [1]
eval: {env: sim, trials: 50, checkpoints: all, prune: none, n_envs: 1, device: cpu}
