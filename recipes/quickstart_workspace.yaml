# Quickstart with the workspace normalizer: the quickstart's grid (one seed here, two in
# recipes/quickstart.yaml) with `train.normalizer: workspace`, to run beside it and compare.
# The normalizer's min/max are the scenarios' table (x ∈ [0.187, 0.987] m, y ∈ [−0.5, 0.5] m)
# and [−π, π] for angles instead of a fit on each cell's target and sim data, so the α = 1
# policy trains on the 4 target demos alone and is one training per seed for all three |D_S|
# (7 trainings instead of the 9 of one normalizer per cell). The datasets are the quickstart's
# (same task ids): in the quickstart's store only the trainings and evaluations run.
#
#   cotrainctl run recipes/quickstart_workspace.yaml      then      cotrainctl report quickstart-workspace
#
# Validation (docs/policy.md, "Normalizers"): success per cell within 2 SE of the quickstart's
# (24 trials, seed 0), and action_mse (m², comparable across normalizers) within its SE.
name: quickstart-workspace
description: The quickstart with one workspace normalizer for every cell.
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 3000, batch_size: 64, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu,
        normalizer: workspace}
datasets:
  target: {env: target, expert: planner, demos: 4, shard_size: 4}
  sim: {env: sim, expert: planner, demos: [25, 100, 400], shard_size: 100}
  test: {demos: 5}
sweep:
  alpha: [natural, 0.5, 1]
eval: {env: target, trials: 24, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
