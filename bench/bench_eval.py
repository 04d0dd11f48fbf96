"""Evaluation throughput: trials per hour with K = 1, 2 envs, batched inference, pruning savings.

    python bench/bench_eval.py                       # tiny policy, 96 px, target env
    python bench/bench_eval.py --preset paper --trials 4 --time-limit 5

The policy is a randomly initialised diffusion policy of the chosen preset (the cost of a
rollout does not depend on the weights); it never succeeds, so every trial runs to the time
limit, the worst case of an evaluation. The pruning section replays the Bayesian rounds on
synthetic checkpoints with known success rates.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def make_policy(preset: str, image_size: int):  # noqa: ANN201 (torch module)
    import torch

    from cotrainctl.data.normalizer import Normalizer
    from cotrainctl.policy.config import PolicyConfig
    from cotrainctl.policy.model import DiffusionPolicy

    rng = np.random.default_rng(0)
    normalizer = Normalizer.fit([{"state": rng.uniform(0.2, 0.9, (100, 3)),
                                  "target": rng.uniform(-0.1, 0.1, (100, 3)),
                                  "action": rng.uniform(0.2, 0.9, (100, 2))}],
                                ("state", "target", "action"))
    torch.manual_seed(0)
    config = PolicyConfig.from_preset(preset, image_size=image_size)
    return DiffusionPolicy(config, normalizer).eval()


def bench_rollouts(policy, env: str, image_size: int, trials: int, time_limit_s: float,
                   n_envs: int) -> dict[str, float]:
    from cotrainctl.evaluate import (
        RolloutConfig,
        RolloutEngine,
        SimEnvFactory,
        TrialSpec,
        evaluation_initial_conditions,
    )

    factory = SimEnvFactory(env, image_size=image_size, time_limit_s=time_limit_s)
    specs = [TrialSpec(i, ic) for i, ic in
             enumerate(evaluation_initial_conditions(env, 0, trials))]
    with RolloutEngine(factory, RolloutConfig(time_limit_s=time_limit_s), n_envs=n_envs,
                       n_obs_steps=policy.n_obs_steps) as engine:
        engine.run(policy, specs[:n_envs])  # warm-up: diagrams built, first renders done
        start = time.perf_counter()
        results = engine.run(policy, specs)
        wall = time.perf_counter() - start
    simulated = sum(r.duration_s for r in results)
    return {"wall_s": wall, "trials_per_hour": 3600 * len(results) / wall,
            "sim_s_per_wall_s": simulated / wall,
            "paper_trials_per_hour": 3600 * simulated / wall / 75.0}


def bench_inference(policy, batch_sizes: list[int], repeats: int) -> dict[int, float]:
    import torch

    side = policy.config.image_size
    ms_per_call = {}
    for batch in batch_sizes:
        rng = np.random.default_rng(batch)
        obs = {"state": rng.uniform(0.4, 0.7, (batch, 2, 3)).astype(np.float32),
               "target": np.zeros((batch, 2, 3), np.float32),
               "overhead_camera": rng.integers(0, 255, (batch, 2, side, side, 3), np.uint8),
               "wrist_camera": rng.integers(0, 255, (batch, 2, side, side, 3), np.uint8)}
        generator = torch.Generator().manual_seed(0)
        policy.predict_action(obs, generator=generator)
        start = time.perf_counter()
        for _ in range(repeats):
            policy.predict_action(obs, generator=generator)
        ms_per_call[batch] = 1000 * (time.perf_counter() - start) / repeats
    return ms_per_call


def bench_pruning(sweeps: int) -> list[tuple[str, float, float, float]]:
    from cotrainctl.evaluate.pruning import simulate_sweep

    rng = np.random.default_rng(0)
    rows = []
    for rates in ([0.2, 0.45, 0.6, 0.75], [0.5, 0.55, 0.62, 0.7, 0.8], [0.1, 0.12, 0.15, 0.3],
                  [0.6, 0.85, 0.9, 0.7], [0.7, 0.72, 0.74, 0.76]):
        outcomes = [simulate_sweep(rates, 200, rng) for _ in range(sweeps)]
        used = float(np.mean([o.trials_used for o in outcomes]))
        full = outcomes[0].trials_without_pruning
        kept = float(np.mean([o.kept_true_best for o in outcomes]))
        picked = float(np.mean([o.selected == int(np.argmax(rates)) for o in outcomes]))
        rows.append((", ".join(f"{r:.2f}" for r in rates), used / full, kept, picked))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="target")
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--time-limit", type=float, default=5.0)
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--sweeps", type=int, default=300)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads for inference (1 is robust on a busy machine: "
                             "OpenMP barriers stall badly when cores are oversubscribed)")
    args = parser.parse_args()

    import os

    import torch

    torch.set_num_threads(args.threads)
    policy = make_policy(args.preset, args.image_size).to(args.device)
    print(f"# rollouts: env {args.env}, preset {args.preset}, {args.image_size} px, "
          f"{args.trials} trials of {args.time_limit:g} s, {os.cpu_count()} cores, "
          f"{args.device}, {args.threads} torch thread(s), load average "
          f"{os.getloadavg()[0]:.1f}")
    print(f"{'K':>3} {'wall s':>8} {'trials/h':>10} {'sim s/wall s':>13} {'75 s trials/h':>14} "
          f"{'speed-up':>9}")
    from cotrainctl.evaluate.scripted import HoldPolicy

    for label, controller in (("diffusion policy", policy), ("no inference (hold)", HoldPolicy())):
        print(f"## {label}")
        base = None
        for n_envs in args.envs:
            row = bench_rollouts(controller, args.env, args.image_size, args.trials,
                                 args.time_limit, n_envs)
            base = base or row["trials_per_hour"]
            print(f"{n_envs:>3} {row['wall_s']:>8.1f} {row['trials_per_hour']:>10.0f} "
                  f"{row['sim_s_per_wall_s']:>13.2f} {row['paper_trials_per_hour']:>14.1f} "
                  f"{row['trials_per_hour'] / base:>9.2f}")

    batches = sorted({1, *args.envs, 4, 8})
    ms = bench_inference(policy, batches, repeats=5)
    print(f"\n# batched inference (DDIM {policy.config.num_inference_steps} steps)")
    print(f"{'batch':>5} {'ms/call':>9} {'ms/sample':>10} {'speed-up vs batch 1':>20}")
    for batch in batches:
        print(f"{batch:>5} {ms[batch]:>9.1f} {ms[batch] / batch:>10.1f} "
              f"{ms[1] * batch / ms[batch]:>20.2f}")

    print(f"\n# Bayesian pruning, rounds 50/50/100 of 200 trials, {args.sweeps} simulated sweeps")
    print(f"{'true success rates':<32} {'trials used':>12} {'kept true best':>15} "
          f"{'picked true best':>17}")
    for rates, fraction, kept, picked in bench_pruning(args.sweeps):
        print(f"{rates:<32} {fraction:>11.0%} {kept:>15.1%} {picked:>17.1%}")


if __name__ == "__main__":
    main()
