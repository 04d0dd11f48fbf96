# Reproduces: the one-hot domain-encoding comparison of Section VI-A (sim-and-real
# discernibility): vanilla cotraining vs a 2-dim domain code in the conditioning (target code
# at inference), on four sim datasets — the figure's two findings:
#   - with a physics gap (the sim data as it is vs its visual gap removed): removing the visual
#     gap lowers success, and a domain code recovers it;
#   - without a physics gap (its physics gap removed vs both gaps removed): the opposite,
#     removing the visual gap raises success.
# Without a visual gap a policy cannot tell the domains apart from pixels, which is where a
# domain code can matter; the rows say which sim data a cell uses (`visual: sim` is the sim's
# own visuals, i.e. no shift, so those cells are sim-sim's policies). The no-gap datasets are
# those of distribution_shifts.yaml's variants without its level-1 colour randomization (one
# factor varied from this study's baseline, the plain sim); the dataset with neither gap is
# the no-physics-gap one rendered with the target's visuals (the action gap, planner vs
# teleop, remains).
#
# Cost: 4 sim datasets × 2 strategies × 2 |D_T| × 2 |D_S| × 3 α = 96 policies × 60k steps
# (5.8 M steps; the 12 vanilla plain-sim ones are shared with sim_sim_scaling.yaml), 96 × 200
# trials; 4 × 2,000 sim demos (the two without a physics gap planned in the target physics,
# the two without a visual gap rendered from the states of the other two).
name: one-hot
description: Vanilla vs one-hot domain conditioning, with and without the visual/physics gap.
policy: {preset: paper}
train: {steps: 60000, batch_size: 128, lr: 2.0e-4, checkpoints: 4, device: cuda}
datasets:
  target: {env: target, expert: teleop, demos: [10, 50], shard_size: 50}
  sim: {env: sim, expert: planner, demos: [500, 2000], shard_size: 50}
  test: {demos: 20}
sweep:
  alpha: [natural, 0.25, 0.5]
  strategy: [vanilla, one_hot]
  zip:
    # the sim data: as it is, no visual gap, no physics gap, neither gap
    - - {datasets.sim.shifts.visual: sim}
      - {datasets.sim.shifts.visual: target}
      - {datasets.sim.shifts.physics: target}
      - {datasets.sim.shifts.physics: target, datasets.sim.shifts.visual: target}
eval: {env: target, trials: 200, time_limit_s: 75, prune: bayesian, device: cuda}
