# Quickstart: a real, small sim-and-sim cotraining study that fits a 2-core laptop.
#
# Target demos come from the human-like teleop model on the target simulation (Drake
# MultibodyPlant physics, warm lights and shadows); sim demos from the planner on the
# quasi-static model (white light). Policies are tiny diffusion policies trained on mixtures
# with ratio α, evaluated in the target simulation with the paper's success criteria.
#
#   cotrainctl run recipes/quickstart.yaml      then      cotrainctl report quickstart
name: quickstart
description: Does cotraining with 50 planner demos help a policy trained on 5 or 10 teleop demos?
policy: {preset: tiny, image_size: 40}
train: {steps: 800, batch_size: 32, lr: 3.0e-4, warmup_steps: 100, checkpoints: 2, device: cpu}
datasets:
  target: {env: target, expert: teleop, demos: [5, 10], shard_size: 5}
  sim: {env: sim, expert: planner, demos: 50, shard_size: 10}
  test: {demos: 6}
sweep:
  alpha: [natural, 0.5, 1]
eval: {env: target, trials: 8, checkpoints: latest, prune: none, n_envs: 1}
