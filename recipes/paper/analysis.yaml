# Reproduces: Section VI "How does cotraining succeed?": binary sim-vs-target probes on the
# observation embedding and the U-Net's final activation of Table II's four cotrained policies,
# kNN attribution of predicted action chunks to D_T vs D_S in target and sim rollouts (Fig. 12,
# |D_T| = 50, |D_S| = 500, α = 0.75), and the behaviour curves of Fig. 10 (|D_T| = 50,
# |D_S| = 2000, natural α) — each policy is evaluated in both environments.
#
# Table II's policies, (|D_T|, |D_S|, α) as the paper lists them: (50, 500, 0.75),
# (50, 2000, 0.75), (10, 500, 0.75) and (10, 2000, 5e-3). The paper's α grid has no 5e-3; its
# natural ratio 10 / 2010 = 0.00498 rounds to it, so that row is `natural`, as is Fig. 10's
# "α = 0.024" (50 / 2050). The paper writes Table II's sizes as |D_R| (they are
# its real-world grid's); here every policy is a sim-and-target one. Vanilla cotraining
# throughout (the one-hot and no-visual-gap contrasts of Section VI-A are one_hot.yaml's).
# Probes run on Table II's four policies, the kNN analysis on Fig. 12's (Table II's first
# row), neither on Fig. 10's. Every policy here is also a cell of sim_sim_scaling.yaml, with
# the same training (and task ids): a store that ran that sweep trains nothing here.
#
# The report's behaviour section draws natural-α cotrained policies first, so Fig. 10's
# policy (in target and in sim) is always among the curves it shows.
#
# Cost: 5 policies × 60k steps (300k steps; none if sim_sim_scaling.yaml ran in the same
# store), 5 × 2 envs × 200 trials, 4 probes and 1 kNN analysis; 50 target + 2,000 sim demos.
name: analysis
description: Why cotraining works — discernibility, coverage and behaviour.
policy: {preset: paper}
train: {steps: 60000, batch_size: 128, lr: 2.0e-4, checkpoints: 4, device: cuda}
datasets:
  target: {env: target, expert: teleop, demos: 50, shard_size: 50}
  sim: {env: sim, expert: planner, demos: 2000, shard_size: 50}
  test: {demos: 20}
sweep:
  eval.env: [target, sim]
  zip:
    # Table II's four rows (the first is Fig. 12's), then Fig. 10's policy
    - - {target_demos: 50, sim_demos: 500, alpha: 0.75, analysis.knn: true}
      - {target_demos: 50, sim_demos: 2000, alpha: 0.75}
      - {target_demos: 10, sim_demos: 500, alpha: 0.75}
      - {target_demos: 10, sim_demos: 2000, alpha: natural}
      - {target_demos: 50, sim_demos: 2000, alpha: natural, analysis.probes: false}
eval: {trials: 200, time_limit_s: 75, prune: bayesian, device: cuda}
analysis: {probes: true, knn: false, knn_k: 3, rollouts: 10}
