# ACT beside the diffusion policy on the quickstart's data, at a size a shared 2-core machine
# runs in well under half an hour of CPU: 4 target demos and 50 sim demos (the quickstart's
# planner on the target and quasi-static sims), α = 0.5 (cotrained) and α = 1 (target only),
# both policy classes at the tiny state preset, one seed, 1500 steps, 20 evaluation trials per
# policy. down_dims is the diffusion U-Net's and cannot be set for ACT, so the diffusion policy
# has the preset's U-Net (64, 128, 256). The policy class is a sweep axis, so both classes
# train on the very same datasets.
# Results: docs/policy.md, "ACT beside diffusion on the quickstart data".
#
#   cotrainctl run recipes/quickstart_act_vs_diffusion.yaml
#   cotrainctl report quickstart-act-vs-diffusion
name: quickstart-act-vs-diffusion
description: ACT and diffusion, cotrained (α = 0.5) and target-only (α = 1), on the same data
policy: {preset: tiny, observations: state}
train: {steps: 1500, batch_size: 64, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: 4, shard_size: 4}
  sim: {env: sim, expert: planner, demos: 50, shard_size: 50}
  test: {demos: 5}
sweep:
  alpha: [0.5, 1]
  policy.class: [diffusion, act]
eval: {env: target, trials: 20, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
