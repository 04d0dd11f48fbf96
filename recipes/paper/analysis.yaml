# Reproduces: Section VI "How does cotraining succeed?": binary sim-vs-target probes on the
# observation embedding and the U-Net's final activation (Table II), kNN attribution of
# predicted action chunks to D_T vs D_S in target and sim rollouts (Fig. 12), and behaviour
# curves of policies deployed in target and in sim (Fig. 10) — each policy is evaluated in
# both environments.
#
# Cost: 3 policies, 3 × 2 envs × 200 trials, plus a probe and a kNN analysis of each;
# 3 × 60k = 180k optimizer steps.
name: analysis
description: Why cotraining works — discernibility, coverage and behaviour.
policy: {preset: paper}
train: {steps: 60000, batch_size: 128, lr: 2.0e-4, checkpoints: 4}
datasets:
  target: {env: target, expert: teleop, demos: 50, shard_size: 50}
  sim: {env: sim, expert: planner, demos: 2000, shard_size: 50}
  test: {demos: 20}
sweep:
  alpha: [natural, 0.25, 0.5]
  eval.env: [target, sim]
eval: {trials: 200, time_limit_s: 75, prune: bayesian}
analysis: {probes: true, knn: true, knn_k: 3, rollouts: 10}
