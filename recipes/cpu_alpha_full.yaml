# A wider α grid at CPU scale, as a full grid: |D_T| 2 and 8 × |D_S| 25 and 400 × six α ×
# two training seeds, state policies, every α trained to the end and evaluated with every
# trial. recipes/cpu_alpha_adaptive.yaml is the same study planned adaptively; run both in one
# store and compare their reports and their compute (docs/adaptive.md, "Measured on real
# policies"). Its α = natural, 0.5 and 1 policies are recipes/cpu_scaling.yaml's own (same task
# ids): in that study's store only α = 0.1, 0.25 and 0.75 train.
#
#   cotrainctl run recipes/cpu_alpha_full.yaml    then    cotrainctl report cpu_alpha_full
name: cpu_alpha_full
description: Six α at |D_T| 2, 8 x |D_S| 25, 400, two seeds, state policies, full grid.
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 3000, batch_size: 64, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: [2, 8], shard_size: 4}
  sim: {env: sim, expert: planner, demos: [25, 400], shard_size: 100}
  test: {demos: 5}
sweep:
  alpha: [natural, 0.1, 0.25, 0.5, 0.75, 1]
  seed: [0, 1]
  only_if:
    # the target-only policy never samples the sim data: one per |D_T| and seed, trained (and
    # normalized) in the |D_S| = 25 cell
    - {axis: alpha, value: 1, when: {sim_demos: [25]}}
eval: {env: target, trials: 24, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
