# The paper's scaling study (recipes/paper/sim_sim_scaling.yaml) at the scale a 2-core CPU
# affords, so that every scaling analysis of the report runs on real policies: the best α per
# cell, the plateau in |D_S|, the gain across |D_T|, the equivalent-target-data multiplier
# (target-only arms at larger |D_T|), both power-law exponents, and the Paper-claims verdicts.
#
# Target demos come from the planner on the target simulation (Drake MultibodyPlant physics,
# SAP, hydroelastic contact), sim demos from the same planner on the quasi-static model: the
# physics gap. State observations (pusher pose, slider pose, goal): no visual gap, and the
# action gap (teleop) is left out. Two training seeds; 24 trials per seed, so every point pools
# 48 trials. Measured: 63 min from an empty store on 2 cores (commit 2f83c52, AMD EPYC, other
# work beside it); `cotrainctl cost recipes/cpu_scaling.yaml` forecasts it from what a store
# has measured. Its figures beside the paper's: docs/cpu-study.md. Resume-safe. The quickstart (recipes/quickstart.yaml) is
# its |D_T| = 4 row, both seeds, task for task: run in one store, the two share those tasks.
#
#   cotrainctl run recipes/cpu_scaling.yaml    then    cotrainctl report cpu-scaling
name: cpu-scaling
description: Sim-sim scaling at CPU scale, |D_T| 2-8 x |D_S| 25-400, two seeds, state policies.
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 3000, batch_size: 64, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: [2, 4, 8, 16, 32], shard_size: 4}
  sim: {env: sim, expert: planner, demos: [25, 100, 400], shard_size: 100}
  test: {demos: 5}
sweep:
  alpha: [natural, 0.5, 1]
  seed: [0, 1]
  only_if:
    # a target-only policy never samples the sim data: one per |D_T| and seed (trained, and
    # normalized, in the smallest |D_S|'s cell) is the baseline of every |D_S| of that |D_T|
    - {axis: alpha, value: 1, when: {sim_demos: [25]}}
    # target-only arms for the equivalent-data multiplier: α = 1 only, one |D_S|
    - {axis: target_demos, value: 16, when: {alpha: [1], sim_demos: [25]}}
    - {axis: target_demos, value: 32, when: {alpha: [1], sim_demos: [25]}}
eval: {env: target, trials: 24, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
