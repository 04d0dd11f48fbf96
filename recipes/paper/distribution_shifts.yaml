# Reproduces: Section V-C "Distribution shifts" (Fig. 9): the paper sets every shift to its
# level 1 and varies one at a time over its four levels, plus the "no visual gap" and
# "no physics gap" sim datasets. Level 1 is γ = 0, r = 0.025, β = 0, no centre-of-mass or goal
# offset and the T; only r is not zero, so the shared baseline is the sim with a colour
# randomization r = 0.025 (`datasets.sim.shifts` below). Every other row adds one shift on top
# of it; zero levels plan no shift at all (canonical shifts), so level 1 of every series is the
# one baseline dataset and its four policies, listed once. The object shift is the paper's one
# dataset of the six other sliders (`object: mixed`, one per episode) against the T. "No visual
# gap" swaps the whole visual section for the target's (so no r); "no physics gap" keeps the
# baseline visuals and swaps the physics. The baseline is not sim-sim's sim data (r = 0 there).
#
# Every row has a visual shift (the baseline's r at least), and appearance never changes what
# the planner does: each dataset is rendered (`render` tasks) from the states of the one with
# its visual shifts removed, so the planner runs for 9 generators only (the plain sim, which
# sim_sim_scaling.yaml generates too, 3 centre-of-mass, 3 goal, mixed objects, target physics).
#
# The α grid is every mixture of sim_sim_scaling.yaml's grid at |D_T| = 50, |D_S| = 2000
# (natural, 0.1, 0.25, 0.5, 0.75; α = 0 and 1 are no mixture): the paper reports the best
# mixture per shift and finds the optimal α rising with colour randomization and goal shift,
# so a grid stopping at 0.5 would censor that optimum at its edge.
#
# Cost: 19 sim datasets of 2,000 demos (baseline, 5 shifts × 3 levels, mixed objects, two gap
# removals: 38,000 demos, all rendered from 18,000 planned ones; ≈ 25 planner-hours saved at
# 2.39 s per demo), × 5 α = 95 policies, 95 × 200 evaluation trials before pruning; 5.7 M
# optimizer steps, on GPUs (`device: cuda`).
name: distribution-shifts
description: Cotraining sensitivity to visual, physics and task shifts of the sim data.
policy: {preset: paper}
train: {steps: 60000, batch_size: 128, lr: 2.0e-4, checkpoints: 4, device: cuda}
datasets:
  target: {env: target, expert: teleop, demos: 50, shard_size: 50}
  # level 1 of every shift: the baseline each row shares
  sim: {env: sim, expert: planner, demos: 2000, shard_size: 50,
        shifts: {color_randomization: 0.025}}
  test: {demos: 20}
sweep:
  alpha: [natural, 0.1, 0.25, 0.5, 0.75]
  zip:
    # one row per sim dataset: the baseline, then one shift at a time at levels 2-4
    - - {datasets.sim.shifts.color_randomization: 0.025}
      - {datasets.sim.shifts.color_mean: 0.05}
      - {datasets.sim.shifts.color_mean: 0.2}
      - {datasets.sim.shifts.color_mean: 0.5}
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
      - {datasets.sim.shifts.object: mixed}
      - {datasets.sim.shifts.visual: target, datasets.sim.shifts.color_randomization: 0.0}
      - {datasets.sim.shifts.physics: target}
eval: {env: target, trials: 200, time_limit_s: 75, prune: bayesian, device: cuda}
