"""Evaluation throughput: rollouts per second with K environments, against K = 1 of the same run.

    python bench/bench_eval.py                    # K = 1, 2, 4; tiny policy, 96 px, target env
    python bench/bench_eval.py --k 1,2,4,8        # on a machine with the cores for it
    python bench/bench_eval.py --preset paper --trials 8 --time-limit 40
    python bench/bench_eval.py --reference-sampler  # + the rollouts with the reference sampler

The policy is a randomly initialised diffusion policy of the chosen preset, written as a
checkpoint (normalizer fitted on a small synthetic dataset) and loaded back the way the ``eval``
task loads one: the cost of a rollout does not depend on the weights. It never succeeds, so
every trial runs to the time limit, the worst case of an evaluation. The same trials run with a
hold policy (no inference) to show what the environments alone scale to. Every K runs the same
trials after a warm-up, the K taking turns; each figure is the best of ``--repeats`` runs.
Then the CPU and wall time of one batch-1 inference call (what every rollout step asks) with the
fast sampler the rollouts use against the reference sampler (``DiffusionPolicy.denoise``),
taking turns in one process: a ratio that holds on a loaded machine, where the K = 2 ratio does
not. Further sections: the cost of batched inference per sample, and the Bayesian pruning replay
on synthetic checkpoints. Trials last the paper's 75 s by default (``--time-limit``): short
trials understate the K scaling, because each trial's reset and last chunk leave a worker idle
(on 2 idle cores, K = 2 against K = 1: × 1.59 with 3 s trials, × 1.79 with 40 s, × 1.90 with
75 s). About 8 minutes on 2 idle cores with the defaults.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402
from _common import Row, emit  # noqa: E402


def make_policy(preset: str, image_size: int, folder: Path):  # noqa: ANN201 (torch module)
    """A random policy of ``preset``, written as a checkpoint in ``folder`` and loaded back."""
    import torch

    from cotrainctl.data.normalizer import Normalizer
    from cotrainctl.policy.config import PolicyConfig
    from cotrainctl.policy.model import DiffusionPolicy
    from cotrainctl.train.checkpoint import CheckpointContents, load_policy, write_checkpoint

    rng = np.random.default_rng(0)
    normalizer = Normalizer.fit([{"state": rng.uniform(0.2, 0.9, (100, 3)),
                                  "target": rng.uniform(-0.1, 0.1, (100, 3)),
                                  "action": rng.uniform(0.2, 0.9, (100, 2))}],
                                ("state", "target", "action"))
    torch.manual_seed(0)
    config = PolicyConfig.from_preset(preset, image_size=image_size)
    policy = DiffusionPolicy(config, normalizer)
    write_checkpoint(folder, CheckpointContents(config=config, normalizer=normalizer,
                                                ema_weights=policy.state_dict(),
                                                info={"step": 0}))
    return load_policy(folder)


def bench_rollouts(policy, env: str, image_size: int, trials: int, time_limit_s: float,
                   ks: list[int], repeats: int) -> dict[int, dict[str, float]]:
    """Best-of-``repeats`` wall time of ``trials`` rollouts for every K in ``ks``.

    The engines of all K are built (and warmed up) first; the runs then take turns — K = 1, 2,
    4, K = 1, 2, 4, … — so that a change of the machine's load hits every K alike.
    """
    from contextlib import ExitStack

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
    config = RolloutConfig(time_limit_s=time_limit_s)
    walls: dict[int, list[float]] = {k: [] for k in ks}
    cpus: dict[int, list[float]] = {k: [] for k in ks}
    loads: dict[int, list[float]] = {k: [] for k in ks}
    simulated: dict[int, float] = {}
    with ExitStack() as stack:
        engines = {k: stack.enter_context(RolloutEngine(factory, config, n_envs=k,
                                                        n_obs_steps=policy.n_obs_steps))
                   for k in ks}
        for k, engine in engines.items():
            engine.run(policy, specs[:k])  # warm-up: diagrams built, first renders done
        for _ in range(repeats):
            for k, engine in engines.items():
                start, cpu = time.perf_counter(), cpu_seconds(engine.worker_pids)
                results = engine.run(policy, specs)
                walls[k].append(time.perf_counter() - start)
                cpus[k].append(cpu_seconds(engine.worker_pids) - cpu)
                loads[k].append(os.getloadavg()[0])
                simulated[k] = sum(r.duration_s for r in results)
    return {k: {"wall_s": min(walls[k]), "rollouts_per_s": trials / min(walls[k]),
                "sim_s_per_wall_s": simulated[k] / min(walls[k]),
                "cpu_s_per_rollout": min(cpus[k]) / trials,
                "load": float(np.mean(loads[k]))} for k in ks}


def cpu_seconds(pids: list[int]) -> float:
    """CPU time (user + system) used so far by this process and the processes ``pids``."""
    times = os.times()
    total = times.user + times.system
    ticks = os.sysconf("SC_CLK_TCK")
    for pid in pids:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / ticks  # utime, stime
    return total


def bench_inference(policy, batch_sizes: list[int], repeats: int) -> dict[int, float]:
    """Milliseconds per ``predict_action`` call for each batch size."""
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


class ReferenceSampling:
    """``policy`` predicting with its reference sampler (``DiffusionPolicy.denoise``: the U-Net
    module and diffusers' DDIM step once per step) instead of the fast one (``sample``)."""

    def __init__(self, policy) -> None:  # noqa: ANN001 (torch module)
        self.policy = policy
        self.n_obs_steps = policy.n_obs_steps
        self.n_action_steps = policy.n_action_steps

    def predict_action(self, obs, *, cfg_weight=None, generator=None) -> np.ndarray:  # noqa: ANN001
        import torch

        policy = self.policy
        weight = policy.config.strategy.cfg_weight if cfg_weight is None else float(cfg_weight)
        with torch.no_grad(), policy.evaluating():
            cond, uncond = policy._inference_conditioning(obs)
            normalized = policy.denoise(cond, uncond=uncond, cfg_weight=weight,
                                        generator=generator)[0]
            return policy.norm.unnormalize("action", normalized).cpu().numpy().astype(np.float32)


def bench_sampler(policy, repeats: int) -> dict[str, float]:  # noqa: ANN001 (torch module)
    """CPU and wall milliseconds per batch-1 ``predict_action`` call: the fast sampler
    (``DiffusionPolicy.sample``) against the reference one (``denoise``), taking turns in this
    process, and the largest difference of their actions (world units, the same noise)."""
    import torch

    side = policy.config.image_size
    rng = np.random.default_rng(1)
    obs = {"state": rng.uniform(0.4, 0.7, (1, 2, 3)).astype(np.float32),
           "target": np.zeros((1, 2, 3), np.float32),
           "overhead_camera": rng.integers(0, 255, (1, 2, side, side, 3), np.uint8),
           "wrist_camera": rng.integers(0, 255, (1, 2, side, side, 3), np.uint8)}

    slow = ReferenceSampling(policy)

    def reference(seed: int) -> np.ndarray:
        return slow.predict_action(obs, generator=torch.Generator().manual_seed(seed))

    def fast(seed: int) -> np.ndarray:
        return policy.predict_action(obs, generator=torch.Generator().manual_seed(seed))

    calls = {"reference": reference, "fast": fast}
    difference = max(float(np.abs(fast(seed) - reference(seed)).max()) for seed in range(3))
    cpu: dict[str, list[float]] = {name: [] for name in calls}
    wall: dict[str, list[float]] = {name: [] for name in calls}
    for index in range(repeats):
        for name, call in calls.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            call(index)
            wall[name].append(1000 * (time.perf_counter() - start))
            cpu[name].append(1000 * (time.process_time() - start_cpu))
    out = {f"{kind}_{name}": float(np.median(values[name]))
           for kind, values in (("cpu", cpu), ("wall", wall)) for name in calls}
    out["max_difference"] = difference
    return out


def bench_pruning(sweeps: int) -> list[tuple[str, float, float, float]]:
    """Trials used, true best kept and picked, for simulated sweeps with known rates."""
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


def _k_list(text: str) -> list[int]:
    try:
        values = sorted({int(v) for v in text.split(",") if v.strip()})
    except ValueError:
        raise argparse.ArgumentTypeError(f"--k takes comma-separated positive integers, got "
                                         f"{text!r}") from None
    if not values or values[0] < 1:
        raise argparse.ArgumentTypeError(f"--k takes comma-separated positive integers, got "
                                         f"{text!r}")
    return values if values[0] == 1 else [1, *values]  # K = 1 is the reference


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="target")
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--k", type=_k_list, default=[1, 2, 4],
                        help="environment counts, comma-separated (K = 1 is always measured)")
    parser.add_argument("--trials", type=int, default=8,
                        help="trials per run (a multiple of every K keeps the envs busy)")
    parser.add_argument("--time-limit", type=float, default=75.0,
                        help="seconds of simulated time per trial (default: the paper's 75 s; "
                             "short trials understate the K scaling: each trial's start and "
                             "end leave a worker idle)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--sweeps", type=int, default=300)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads of the K = 1 run (1 is robust on a busy machine: "
                             "OpenMP barriers stall badly when cores are oversubscribed); "
                             "with K > 1 the engine uses the cores the workers leave")
    parser.add_argument("--reference-sampler", action="store_true",
                        help="also run the rollouts with the reference sampler (denoise), the "
                             "speed before the fast sampler, in the same run")
    parser.add_argument("--sampler-repeats", type=int, default=40,
                        help="batch-1 inference calls per sampler (fast and reference take "
                             "turns)")
    parser.add_argument("--skip-extras", action="store_true",
                        help="only the rollout table (no inference or pruning sections)")
    args = parser.parse_args()

    import torch

    from cotrainctl.evaluate.scripted import HoldPolicy

    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        policy = make_policy(args.preset, args.image_size, Path(tmp) / "checkpoint")
    print(f"# rollouts: env {args.env}, preset {args.preset}, {args.image_size} px, "
          f"{args.trials} trials of {args.time_limit:g} s, K = {args.k}, "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}", flush=True)
    rows: list[Row] = []
    loads: list[float] = []
    controllers = [("diffusion policy", policy), ("hold policy", HoldPolicy())]
    if args.reference_sampler:
        controllers.insert(1, ("diffusion policy, reference sampler", ReferenceSampling(policy)))
    for label, controller in controllers:
        runs = bench_rollouts(controller, args.env, args.image_size, args.trials,
                              args.time_limit, args.k, args.repeats)
        reference = runs[1]["rollouts_per_s"]
        for n_envs, run in runs.items():
            loads.append(run["load"])
            print(f"  {label}, K = {n_envs}: {run['rollouts_per_s']:.3f} rollouts/s "
                  f"(× {run['rollouts_per_s'] / reference:.2f}), "
                  f"{run['sim_s_per_wall_s']:.2f} sim s per wall s, "
                  f"{run['cpu_s_per_rollout']:.2f} CPU s per rollout, load {run['load']:.2f}",
                  flush=True)
            rows.append(Row(f"rollouts/s, {label}, K = {n_envs}", "K = 1, same run", reference,
                            run["rollouts_per_s"], "rollouts/s",
                            extra={"k": n_envs, "wall_s": run["wall_s"], "load": run["load"],
                                   "sim_s_per_wall_s": run["sim_s_per_wall_s"],
                                   "cpu_s_per_rollout": run["cpu_s_per_rollout"]}))

    sampler_load = os.getloadavg()[0]
    sampler = bench_sampler(policy, repeats=args.sampler_repeats)
    print(f"  inference, batch 1, {torch.get_num_threads()} thread(s): "
          f"{sampler['cpu_fast']:.1f} CPU ms per call, reference sampler "
          f"{sampler['cpu_reference']:.1f} (× {sampler['cpu_reference'] / sampler['cpu_fast']:.2f}"
          f"); actions differ by at most {sampler['max_difference']:.1e}; load "
          f"{sampler_load:.2f}", flush=True)
    for kind in ("cpu", "wall"):
        rows.append(Row(f"{kind} ms per inference call, batch 1, fast sampler",
                        "reference sampler (denoise), same run", sampler[f"{kind}_reference"],
                        sampler[f"{kind}_fast"], "ms", higher_is_better=False,
                        extra={"load": sampler_load, "threads": torch.get_num_threads(),
                               "max_action_difference": sampler["max_difference"]}))
    extras = ""
    if not args.skip_extras:
        batches = sorted({1, *args.k})
        ms = bench_inference(policy, batches, repeats=5)
        for batch in batches[1:]:
            rows.append(Row(f"ms per sample, batched inference, batch {batch}", "batch 1",
                            ms[1], ms[batch] / batch, "ms/sample", higher_is_better=False))
        lines = [f"Bayesian pruning, rounds 50/50/100 of 200 trials, {args.sweeps} simulated "
                 f"sweeps", f"{'true success rates':<32} {'trials used':>12} "
                 f"{'kept true best':>15} {'picked true best':>17}"]
        for rates, fraction, kept, picked in bench_pruning(args.sweeps):
            lines.append(f"{rates:<32} {fraction:>11.0%} {kept:>15.1%} {picked:>17.1%}")
        extras = "\n" + "\n".join(lines)
    notes = (f"env {args.env}, preset {args.preset} (random weights, never succeeds), "
             f"{args.image_size} px, {args.trials} trials of {args.time_limit:g} s per run, best "
             f"of {args.repeats}; K = 1 with {args.threads} torch thread(s); load average during "
             f"the runs {min(loads):.2f}–{max(loads):.2f}" + extras)
    emit("eval", rows, notes)


if __name__ == "__main__":
    main()
