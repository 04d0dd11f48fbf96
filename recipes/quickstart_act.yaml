# Quickstart with ACT: recipes/quickstart.yaml with the action chunking transformer (a CVAE
# over the action chunk, L1 + 10·KL; docs/policy.md#act) instead of the diffusion policy. Same
# data, mixtures, training budget and evaluation, so the two reports compare class against
# class: a state ACT at the tiny preset (one token per pose, 2 + 2 transformer layers of width
# 64), 16 actions predicted and 8 executed per chunk, as the diffusion policy does.
#
#   cotrainctl run recipes/quickstart_act.yaml      then      cotrainctl report quickstart-act
name: quickstart-act
description: Does cotraining with 25-400 sim demos help an ACT policy trained on 4 target demos?
policy: {class: act, preset: tiny, observations: state}
train: {steps: 3000, batch_size: 64, lr: 1.0e-3, warmup_steps: 100, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: 4, shard_size: 4}
  sim: {env: sim, expert: planner, demos: [25, 100, 400], shard_size: 100}
  test: {demos: 5}
sweep:
  alpha: [natural, 0.5, 1]
eval: {env: target, trials: 24, time_limit_s: 40, checkpoints: latest, prune: none, n_envs: 1}
