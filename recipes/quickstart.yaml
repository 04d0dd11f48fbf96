# Quickstart: a real, small sim-and-sim cotraining study that fits a 2-core laptop (~19 min
# with the install), answered in success rate, with two training seeds pooled (48 trials per
# point).
#
# Target demos come from the planner on the target simulation (Drake MultibodyPlant physics:
# SAP, hydroelastic contact); sim demos from the same planner on the quasi-static model. The
# physics gap of the paper is there; its action gap (teleop targets) is left out, and with
# state observations (pusher pose, slider pose, goal — no cameras) so is the visual gap:
# recipes/quickstart_pixels.yaml is the pixel version. Policies are small state diffusion
# policies trained on mixtures with ratio α and evaluated in the target simulation with the
# paper's success criteria (40 s instead of 75 s: the demos finish in about 15 s). Two
# training seeds; the target-only policy (α = 1) trains once per seed, in the |D_S| = 25 cell
# (normalized over its target and sim data), and is the baseline of all three |D_S|: 14
# trainings and 14 evaluations. It is recipes/cpu_scaling.yaml's
# |D_T| = 4 row task for task: run in one store, the two share those tasks.
#
#   cotrainctl run recipes/quickstart.yaml      then      cotrainctl report quickstart
name: quickstart
description: Does cotraining with 25-400 sim demos help a policy trained on 4 target demos?
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 3000, batch_size: 64, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: 4, shard_size: 4}
  sim: {env: sim, expert: planner, demos: [25, 100, 400], shard_size: 100}
  test: {demos: 5}
sweep:
  alpha: [natural, 0.5, 1]
  seed: [0, 1]
  only_if:
    # the target-only policy never samples the sim data: one per seed (trained, and
    # normalized, in the smallest |D_S|'s cell) is the baseline of every |D_S|
    - {axis: alpha, value: 1, when: {sim_demos: [25]}}
eval: {env: target, trials: 24, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
