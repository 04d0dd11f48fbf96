# Reproduces: Section IV "Real-world experiments" — Fig. 3 (success vs α for |D_R| × |D_S|)
# and Table "does cotraining improve performance".
#
# Real demonstrations are imported (never modified): give the path on the command line,
#   cotrainctl run recipes/paper/real_world_cotraining.yaml \
#       datasets.target.path=/data/pusht_real.zarr datasets.test.path=/data/pusht_real_test.zarr
# Policies are judged on the robot by an operator against the 20 fixed initial conditions:
#   cotrainctl export TASK -o bundle/      (run it on the robot)
#   cotrainctl record TASK --trials results.csv
# Cost: 36 policies (one per cell: one normalizer per cell), 36 × 20 = 720 real trials,
# 4,000 sim demos; paper preset, 60k steps at batch 64: 2.2 M optimizer steps in all.
name: real-world-cotraining
description: Sim-and-real cotraining with imported real demonstrations.
policy: {preset: paper}
train: {steps: 60000, batch_size: 64, lr: 1.0e-4, checkpoints: 4, device: cuda}
datasets:
  target: {path: data/pusht_real.zarr, demos: [10, 50, 150]}
  sim: {env: sim, expert: planner, demos: [500, 2000], shard_size: 50}
  test: {path: data/pusht_real_test.zarr}
sweep:
  alpha: [0, natural, 0.25, 0.5, 0.75, 1]
eval: null
