# Reproduces: Section VII-B "Alternative cotraining loss" — the section's figure of success
# rates for the vanilla, adversarial and MMD losses (the paper reports these results in that
# figure only; its tables are I, the sim2target gap, and II, the binary probes): vanilla
# cotraining vs an MMD penalty and an adversarial domain loss on the observation embedding,
# λ swept 1e-4…1. This recipe gives the figure's target-sim panel.
#
# Cost: (1 + 5 + 5) variants × 2 α = 22 policies × 60k steps (1.3 M steps), 22 × 200 trials,
# on GPUs (`device: cuda`).
name: alternative-losses
description: Vanilla vs MMD vs adversarial representation alignment.
policy: {preset: paper}
train: {steps: 60000, batch_size: 128, lr: 2.0e-4, checkpoints: 4, device: cuda}
datasets:
  target: {env: target, expert: teleop, demos: 50, shard_size: 50}
  sim: {env: sim, expert: planner, demos: 2000, shard_size: 50}
  test: {demos: 20}
sweep:
  alpha: [natural, 0.25]
  zip:
    - - {strategy: vanilla}
      - {strategy: mmd, loss_weight: 0.0001}
      - {strategy: mmd, loss_weight: 0.001}
      - {strategy: mmd, loss_weight: 0.01}
      - {strategy: mmd, loss_weight: 0.1}
      - {strategy: mmd, loss_weight: 1.0}
      - {strategy: adversarial, loss_weight: 0.0001}
      - {strategy: adversarial, loss_weight: 0.001}
      - {strategy: adversarial, loss_weight: 0.01}
      - {strategy: adversarial, loss_weight: 0.1}
      - {strategy: adversarial, loss_weight: 1.0}
eval: {env: target, trials: 200, time_limit_s: 75, prune: bayesian, device: cuda}
