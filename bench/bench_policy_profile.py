"""Where a quickstart policy's time goes: its training step, op by op, and its evaluation, split
into simulation, denoising and the rest, with a plain-torch replica measured beside it.

The quickstart's state policy (U-Net 32/64/128, batch 64, one torch thread, as each of the two
trainings of a 2-core machine runs) is built by cotrainctl's ``Trainer`` on synthetic episodes:

* **training step**: cotrainctl's ``optimizer_step`` (its batch drawn from memory) against the
  replica of ``bench/_replica.py`` on one pre-made batch, alternating ``--rounds`` rounds of
  ``--steps`` steps; the same step under bfloat16 autocast (``train.bf16``); then one profiled
  round grouped by operator (convolutions, GroupNorm, Mish, linear layers, optimizer and EMA,
  the rest), and the convolutions' arithmetic rate from their FLOP count;
* **evaluation**: ``--trials`` rollouts of ``--time-limit`` s in the target simulation with the
  EMA weights of the bench's few training steps on synthetic episodes (the policy never
  succeeds, so every trial runs to the limit: the worst case of an evaluation), the wall time split into environment steps (the Drake
  simulation), policy calls (10 DDIM steps each) and the rest; the batch-1 call against the
  replica's;
* **per policy**: 3,000 steps and 24 trials of 40 s, what the quickstart trains and evaluates
  (scaled from the measured seconds per step and per simulated second), and the bound: what a
  policy would cost with training and denoising free.

Usage: python bench/bench_policy_profile.py [--rounds 5] [--steps 20] [--trials 4]
       [--time-limit 40]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from _common import Row, emit  # noqa: E402
from bench_train import (  # noqa: E402
    Setup,
    alternate,
    build_replica,
    build_trainer,
    replica_batch,
)

from cotrainctl.policy.config import PolicyConfig  # noqa: E402
from cotrainctl.train.trainer import data_keys  # noqa: E402

QUICKSTART_STEPS, QUICKSTART_TRIALS, QUICKSTART_TIME_LIMIT_S = 3000, 24, 40.0
#: operator-name fragments → the group a profile row is counted in (first match wins)
GROUPS = (("convolution", "convolutions"), ("group_norm", "GroupNorm"), ("mish", "Mish"),
          ("addmm", "linear"), ("aten::mm", "linear"), ("adam", "optimizer + EMA"),
          ("lerp", "optimizer + EMA"), ("zero_grad", "optimizer + EMA"))


def timed(function: Callable[..., Any], total: list[float],
          clock: Callable[[], float] = time.perf_counter) -> Callable[..., Any]:
    """``function``, adding the seconds of each call (by ``clock``) to ``total[0]``."""
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = clock()
        try:
            return function(*args, **kwargs)
        finally:
            total[0] += clock() - start
    return wrapper


def profile_groups(step: Callable[[], object], steps: int) -> tuple[dict[str, float], float]:
    """Self CPU milliseconds per step of each operator group, and the convolutions' GFLOP."""
    from torch.profiler import ProfilerActivity, profile
    from torch.utils.flop_counter import FlopCounterMode

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            step()
    groups: dict[str, float] = {}
    for event in prof.key_averages():
        name = event.key.lower()
        group = next((g for fragment, g in GROUPS if fragment in name), "the rest")
        groups[group] = groups.get(group, 0.0) + event.self_cpu_time_total / 1e3 / steps
    counter = FlopCounterMode(display=False)
    with counter:
        step()
    flops = counter.get_flop_counts()["Global"]
    conv = sum(v for k, v in flops.items() if "convolution" in str(k))
    return groups, conv / 1e9


def training_rows(trainer: Any, rounds: int, steps: int) -> tuple[list[Row], dict[str, Any]]:
    config = trainer.policy_config
    torch.manual_seed(0)
    from _replica import ReplicaTrainer

    replica = ReplicaTrainer(build_replica(config))
    batch, _ = trainer.next_batch()
    plain = replica_batch(batch, config)

    def ours() -> None:
        for _ in range(steps):
            trainer.optimizer_step()

    def theirs() -> None:
        for _ in range(steps):
            replica.step(plain)

    def bf16() -> None:
        trainer.config = fp32_config.replace(bf16=True)
        try:
            ours()
        finally:
            trainer.config = fp32_config

    fp32_config = trainer.config
    ours_s, theirs_s = alternate(ours, theirs, rounds)
    bf16_s, fp32_s = alternate(bf16, ours, rounds)
    step_ms = 1e3 * statistics.median(ours_s) / steps
    rows = [Row("training step, quickstart state policy, batch 64", "plain-torch replica",
                1e3 * statistics.median(theirs_s) / steps, step_ms, "ms/step",
                higher_is_better=False, extra={"ours_s": ours_s, "replica_s": theirs_s}),
            Row("training step under bfloat16 autocast (train.bf16)", "the same step in float32",
                1e3 * statistics.median(fp32_s) / steps, 1e3 * statistics.median(bf16_s) / steps,
                "ms/step", higher_is_better=False, extra={"bf16_s": bf16_s, "fp32_s": fp32_s})]
    groups, conv_gflop = profile_groups(trainer.optimizer_step, steps)
    conv_ms = groups.get("convolutions", 0.0)
    profile = {"step_ms": step_ms, "groups_ms": groups, "conv_gflop": conv_gflop,
               "conv_gflops_per_s": conv_gflop / (conv_ms / 1e3) if conv_ms else None}
    return rows, profile


def evaluation_rows(trainer: Any, trials: int, time_limit_s: float, rounds: int
                    ) -> tuple[list[Row], dict[str, Any]]:
    from _replica import ReplicaTrainer

    from cotrainctl.evaluate import (
        RolloutConfig,
        RolloutEngine,
        SimEnvFactory,
        TrialSpec,
        evaluation_initial_conditions,
    )

    policy = trainer.ema.averaged.eval()
    sim, calls = [0.0], [0.0]
    factory = SimEnvFactory("target", {}, time_limit_s=time_limit_s, render=False)

    def make_env() -> Any:
        env = factory()
        env.step = timed(env.step, sim)
        return env

    policy.predict_action = timed(policy.predict_action, calls)
    specs = [TrialSpec(i, ic) for i, ic in
             enumerate(evaluation_initial_conditions("target", 0, trials))]
    with RolloutEngine(make_env, RolloutConfig(time_limit_s=time_limit_s), n_envs=1,
                       n_obs_steps=policy.n_obs_steps) as engine:
        engine.run(policy, specs[:1])  # warm-up: the diagram built, the sampler traced
        sim[0] = calls[0] = 0.0
        start = time.perf_counter()
        results = engine.run(policy, specs)
        wall = time.perf_counter() - start
    del policy.predict_action
    simulated = sum(r.duration_s for r in results)
    split = {"wall_s": wall, "sim_s": sim[0], "policy_s": calls[0],
             "rest_s": wall - sim[0] - calls[0], "simulated_s": simulated,
             "successes": sum(r.success for r in results)}
    # the batch-1 call against the replica's (its DDIM loop, the textbook way)
    config = trainer.policy_config
    torch.manual_seed(0)
    replica = ReplicaTrainer(build_replica(config))
    one = trainer.test_windows.sample(np.array([0]), data_keys(config))
    one_plain = replica_batch({k: torch.from_numpy(v) for k, v in one.items()}, config)
    generator = torch.Generator()
    with torch.inference_mode():
        ours, theirs = alternate(lambda: policy.predict_action(one, generator=generator),
                                 lambda: replica.ema.predict(one_plain), 20 * rounds)
    rows = [Row("policy call at batch 1 (DDIM-10), quickstart state policy",
                "plain-torch replica", 1e3 * statistics.median(theirs),
                1e3 * statistics.median(ours), "ms", higher_is_better=False),
            Row(f"evaluation: simulated seconds per wall second ({trials} trials of "
                f"{time_limit_s:g} s)", "real time", 1.0, simulated / wall, "sim s / s")]
    return rows, split


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20, help="training steps per round")
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--time-limit", type=float, default=40.0)
    args = parser.parse_args()
    for name in ("rounds", "steps", "trials"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.time_limit <= 0:
        parser.error(f"--time-limit must be > 0, got {args.time_limit}")
    torch.set_num_threads(1)
    config = PolicyConfig.from_preset("tiny", observations="state", down_dims=(32, 64, 128))
    with tempfile.TemporaryDirectory() as tmp:
        trainer, _ = build_trainer(Setup("quickstart", config, 64), Path(tmp))
        rows, profile = training_rows(trainer, args.rounds, args.steps)
        eval_rows, split = evaluation_rows(trainer, args.trials, args.time_limit, args.rounds)
    rows += eval_rows
    # a quickstart evaluation: 24 trials of 40 s, every one to the limit (the worst case)
    step_s = profile["step_ms"] / 1e3
    simulated = QUICKSTART_TRIALS * QUICKSTART_TIME_LIMIT_S
    train_s = QUICKSTART_STEPS * step_s
    eval_s = simulated * split["wall_s"] / split["simulated_s"]
    sim_s = simulated * split["sim_s"] / split["simulated_s"]
    groups = sorted(profile["groups_ms"].items(), key=lambda kv: -kv[1])
    total_ms = sum(v for _, v in groups)
    lines = [
        "training step by operator group (self CPU ms per step, share): " + "; ".join(
            f"{g} {ms:.2f} ({100 * ms / total_ms:.0f} %)" for g, ms in groups),
        f"convolutions: {profile['conv_gflop']:.2f} GFLOP per step"
        + (f" at {profile['conv_gflops_per_s']:.0f} GFLOP/s" if profile["conv_gflops_per_s"]
           else ""),
        f"evaluation, {args.trials} trials of {args.time_limit:g} s (never succeeding): "
        f"{split['wall_s']:.1f} s wall = simulation {split['sim_s']:.1f} s "
        f"({100 * split['sim_s'] / split['wall_s']:.0f} %) + policy calls "
        f"{split['policy_s']:.1f} s ({100 * split['policy_s'] / split['wall_s']:.0f} %) + "
        f"the rest {split['rest_s']:.1f} s",
        f"per quickstart policy ({QUICKSTART_STEPS} steps, {QUICKSTART_TRIALS} trials of "
        f"{QUICKSTART_TIME_LIMIT_S:g} s, every trial to the limit): training {train_s:.0f} s + evaluation {eval_s:.0f} s = "
        f"{train_s + eval_s:.0f} s; with training and denoising free it would still cost the "
        f"simulation's {sim_s:.0f} s, a bound of {(train_s + eval_s) / sim_s:.1f}× on any "
        "speed-up that keeps the physics",
    ]
    conv_s = QUICKSTART_STEPS * profile["groups_ms"].get("convolutions", 0.0) / 1e3
    if conv_s:
        lines.append(
            f"keeping the convolutions' arithmetic as it is ({conv_s:.0f} s of training): with "
            f"every other training operator free, {(train_s + eval_s) / (conv_s + eval_s):.2f}× "
            f"per policy; with denoising free too, {(train_s + eval_s) / (conv_s + sim_s):.2f}×")

    emit("policy_profile", rows, "\n".join(lines))


if __name__ == "__main__":
    main()
