# Reproduces: Section IV-D "Finetuning comparison" (Fig. 4): on the real robot, sim-only
# pretraining then finetuning on D_R, versus cotraining, versus cotraining then finetuning
# (lr ÷ 10, as the paper's appendix says). The sim-and-sim version (Fig. 7) is finetuning.yaml.
#
# Real demonstrations are imported (never modified): give the paths on the command line, the
# same as for real_world_cotraining.yaml,
#   cotrainctl run recipes/paper/real_world_finetuning.yaml \
#       datasets.target.path=/data/pusht_real.zarr datasets.test.path=/data/pusht_real_test.zarr
# The pretrained and cotrained policies are that recipe's at these cells (same data, training
# and task ids): a store that ran it trains only the finetunings here. The paper does not list
# the sizes of Fig. 4; this recipe takes the low and medium data regimes, |D_R| ∈ {10, 50} (as
# its sim-and-sim finetuning sweep does), at both |D_S|, and the real-world α grid without
# α = 1 (a real-only policy has nothing to finetune).
#
# The paper finetunes the cotrained policy of the optimal α, known only once an operator has
# judged the cotrained policies; the plan is fixed before that, so every cotrained α is
# finetuned (GPU time only) and the operator runs just the finetuned policy of each cell's
# best α (real_world_cotraining's report names it) beside the sim-only finetunings. To plan
# only those, set `finetune.cotrain_alpha` (per cell with `sweep.zip` rows). With no
# simulated evaluation to choose a checkpoint, a finetuning starts from its parent's latest.
# Policies are judged on the robot against the 20 fixed initial conditions:
#   cotrainctl export TASK -o bundle/      (run it on the robot)
#   cotrainctl record TASK --trials results.csv
#
# Cost: 2 |D_R| × 2 |D_S| × 5 α = 20 policies (4 sim-only, 16 cotrained; 60k steps at batch 64:
# 1.2 M steps, none if real_world_cotraining.yaml ran in the same store) + 20 finetunings
# (10k steps: 0.2 M steps), on GPUs (`device: cuda`); 8 finetuned policies × 20 = 160 real
# trials (the sim-only and best-α ones; 400 to judge every finetuning); 2,000 sim demos.
name: real-world-finetuning
description: Real-world sim-only pretrain + finetune vs cotrain vs cotrain + finetune.
policy: {preset: paper}
train: {steps: 60000, batch_size: 64, lr: 1.0e-4, checkpoints: 4, device: cuda}
finetune: {steps: 10000, lr_scale: 0.1, checkpoints: 4, variants: [sim_only, cotrain]}
datasets:
  target: {path: data/pusht_real.zarr, demos: [10, 50]}
  sim: {env: sim, expert: planner, demos: [500, 2000], shard_size: 50}
  test: {path: data/pusht_real_test.zarr}
sweep:
  alpha: [0, natural, 0.25, 0.5, 0.75]
eval: null
