# Reproduces: Section V-B "Single-task cotraining asymptotes" — Fig. 6 (success vs α per
# |D_S|, one panel per |D_T|), Fig. 8 (plateaus and the equivalent-target-data multiplier) and,
# from the same policies' offline metrics, the power laws of Section VI-B (Fig. 11).
#
# The multiplier inverts the target-only curve (success vs |D_T|): with target-only policies at
# |D_T| ∈ {10, 50, 150} only, it cannot exceed 3× at |D_T| = 50 and is only a lower bound at
# 150. Target-only (α = 1) arms at |D_T| = 300 and 600 extend that curve; they are arms, not a
# grid row: `only_if` keeps those sizes only at α = 1 and |D_S| = 2000 (the sim data of a
# target-only policy only enters its normalizer), so they add two policies and no α cells.
#
# Cost: 103 grid policies (one per cell: every α of a cell, the α = 0 and α = 1 baselines
# included, shares the normalizer fitted on the cell's target and sim data) + 2 target-only
# arms = 105 policies, 105 × 200 = 21,000 evaluation trials before pruning (Bayesian pruning of
# 4 checkpoints typically saves 40–60 %), 4,000 sim + 600 target + 20 test demos (the two arms
# add 450 target demos, ≈ 2.4 CPU-hours of the teleop model at 3.1 demos/min), 105 × 60k =
# 6.3 M optimizer steps at batch 128, on GPUs (`device: cuda` below asks every train and eval
# task for one; override with train.device=cpu eval.device=cpu to run on CPUs).
#
# The paper fits its power laws to every checkpoint of the natural-α policies; the report fits
# the checkpoint each policy's evaluation chose (its selection column says so).
name: sim-sim-scaling
description: Sim-and-sim cotraining over |D_T| × |D_S| × α with the paper's grid.
policy: {preset: paper}
train: {steps: 60000, batch_size: 128, lr: 2.0e-4, checkpoints: 4, device: cuda}
datasets:
  target: {env: target, expert: teleop, demos: [10, 50, 150, 300, 600], shard_size: 50}
  sim: {env: sim, expert: planner, demos: [100, 250, 500, 2000, 4000], shard_size: 50}
  test: {demos: 20}
sweep:
  alpha: [0, natural, 0.1, 0.25, 0.5, 0.75, 1]
  # α = 0.1 is added where the natural ratio is small (< 0.1) or close to 0.25
  only_if:
    - {axis: alpha, value: 0.1, when: {target_demos: [10, 50]}}
    - {axis: alpha, value: 0.1, when: {target_demos: [150], sim_demos: [500, 2000, 4000]}}
    # target-only arms for the equivalent-data multiplier (Fig. 8): α = 1 only, one |D_S|
    - {axis: target_demos, value: 300, when: {alpha: [1], sim_demos: [2000]}}
    - {axis: target_demos, value: 600, when: {alpha: [1], sim_demos: [2000]}}
eval: {env: target, trials: 200, time_limit_s: 75, checkpoints: all, prune: bayesian,
       rounds: [50, 50, 100], device: cuda}
report: {best_alpha: true, plateaus: true, power_laws: [test_loss, action_mse],
         power_law_points: all_checkpoints}
