# Reproduces: Section V-C "Distribution shifts" (Fig. 9): one shift of the sim data at a time,
# each at the paper's four levels, plus the "no visual gap" and "no physics gap" sim datasets.
#
# Cost: 1 unshifted + 22 shifted + 2 gap-removed sim datasets of 2,000 demos (50,000 demos),
# × 4 α = 100 policies, 100 × 200 evaluation trials before pruning; 6 M optimizer steps.
name: distribution-shifts
description: Cotraining sensitivity to visual, physics and task shifts of the sim data.
policy: {preset: paper}
train: {steps: 60000, batch_size: 128, lr: 2.0e-4, checkpoints: 4}
datasets:
  target: {env: target, expert: teleop, demos: 50, shard_size: 50}
  sim: {env: sim, expert: planner, demos: 2000, shard_size: 50}
  test: {demos: 20}
sweep:
  alpha: [natural, 0.1, 0.25, 0.5]
  zip:
    # one row per sim dataset: each shift alone at each paper level
    - - {datasets.sim.shifts.color_mean: 0.0}
      - {datasets.sim.shifts.color_mean: 0.05}
      - {datasets.sim.shifts.color_mean: 0.2}
      - {datasets.sim.shifts.color_mean: 0.5}
      - {datasets.sim.shifts.color_randomization: 0.025}
      - {datasets.sim.shifts.color_randomization: 0.1}
      - {datasets.sim.shifts.color_randomization: 0.5}
      - {datasets.sim.shifts.color_randomization: 1.7320508}
      - {datasets.sim.shifts.camera_yaw: -0.19634954}
      - {datasets.sim.shifts.camera_yaw: -0.39269908}
      - {datasets.sim.shifts.camera_yaw: -0.78539816}
      - {datasets.sim.shifts.com_y_offset: 0.03}
      - {datasets.sim.shifts.com_y_offset: -0.03}
      - {datasets.sim.shifts.com_y_offset: -0.06}
      - {datasets.sim.shifts.goal_y_offset: -0.025}
      - {datasets.sim.shifts.goal_y_offset: -0.05}
      - {datasets.sim.shifts.goal_y_offset: -0.10}
      - {datasets.sim.shifts.object: square}
      - {datasets.sim.shifts.object: bar}
      - {datasets.sim.shifts.object: L}
      - {datasets.sim.shifts.object: plus}
      - {datasets.sim.shifts.object: U}
      - {datasets.sim.shifts.object: Z}
      - {datasets.sim.shifts.visual: target}
      - {datasets.sim.shifts.physics: target}
eval: {env: target, trials: 200, time_limit_s: 75, prune: bayesian}
