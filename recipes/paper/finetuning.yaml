# Reproduces: the finetuning comparison of Sections IV-D and V-B in the sim-and-sim setup
# (Fig. 7): sim-only pretraining then finetuning on D_T, versus cotraining, versus cotraining
# then finetuning. The real-world version (Fig. 4) is real_world_finetuning.yaml.
#
# The α grid is sim_sim_scaling.yaml's at these sizes: the paper adds α = 0.1 where the natural
# ratio is small or close to 0.25, which at |D_T| ∈ {10, 50} is every cell, so the cotrained
# policies are that sweep's (same training, same task ids). α = 1 is left out: a target-only
# policy has nothing to finetune.
#
# The paper finetunes the cotrained policy of the optimal α. Which α that is is known only once
# the cotrained policies are evaluated, and a plan is fixed before anything runs, so this
# recipe finetunes every cotrained α and the analysis keeps, per (|D_T|, |D_S|), the finetuned
# policy of the α that the *cotrained* evaluations chose — one choice of α per arm, like the
# cotrain arm's, instead of a second maximum over the finetuned ones. The 32 finetunings of the
# other α cost 11 % of the training steps. To finetune only α* (a second stage after a first
# run's report), set `finetune.cotrain_alpha` (per cell with `sweep.zip` rows). Every
# finetuning starts, as in the paper, from the checkpoint its parent's evaluation chose: a
# finetune task takes that evaluation as an input and runs after it.
#
# Cost: 2 × 4 sim-only + 2 × 4 × 5 cotrained policies (one normalizer per cell), each finetuned
# (lr ÷ 10, 10k steps): 48 trainings (2.9 M steps) + 48 finetunings (0.48 M steps),
# 96 evaluations × 200 trials, all on GPUs (`device: cuda`).
name: finetuning
description: Sim-only pretrain + finetune vs cotrain vs cotrain + finetune.
policy: {preset: paper}
train: {steps: 60000, batch_size: 128, lr: 2.0e-4, checkpoints: 4, device: cuda}
finetune: {steps: 10000, lr_scale: 0.1, checkpoints: 4, variants: [sim_only, cotrain]}
datasets:
  target: {env: target, expert: teleop, demos: [10, 50], shard_size: 50}
  sim: {env: sim, expert: planner, demos: [100, 250, 500, 2000], shard_size: 50}
  test: {demos: 20}
sweep:
  alpha: [0, natural, 0.1, 0.25, 0.5, 0.75]
eval: {env: target, trials: 200, time_limit_s: 75, prune: bayesian, device: cuda}
