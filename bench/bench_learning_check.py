"""The learning check: run a check recipe end to end on a fresh store and print its figures.

Runs ``cotrainctl run <recipe>`` (default ``recipes/checks/state_learning.yaml``) in a new
store, then reads the store: wall time, time per task kind, training steps per second, and the
evaluation's success rate ± SE per checkpoint (the success curve against training steps when
the recipe evaluates every checkpoint). The state check passes with >= 80 % success over >= 50
trials within 20 minutes; the pixel check with >= 80 % over >= 50 trials at its best checkpoint,
the training within 60 minutes (2 CPU cores).

Usage:
    python bench/bench_learning_check.py                                  # the state check
    python bench/bench_learning_check.py --recipe recipes/checks/pixel_learning.yaml
    python bench/bench_learning_check.py --recipe recipes/checks/pixel_learning.yaml \\
        --device cuda                        # on a GPU machine: bf16 autocast in training
    python bench/bench_learning_check.py --store /tmp/check train.steps=2000   # overrides
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
STATE_CHECK = ROOT / "recipes" / "checks" / "state_learning.yaml"
PIXEL_CHECK = ROOT / "recipes" / "checks" / "pixel_learning.yaml"
#: the bar of the state check: success rate, trials, wall minutes on 2 CPU cores
PASS_RATE, PASS_TRIALS, PASS_MINUTES = 0.8, 50, 20.0
#: the pixel check's bar on the time: minutes of training (not of the whole run) on 2 cores
PIXEL_TRAIN_MINUTES = 60.0


def run_recipe(recipe: Path, store: Path, overrides: list[str]) -> tuple[int, float]:
    """Run the recipe on ``store``; (exit code, wall seconds)."""
    cli = Path(sys.executable).with_name("cotrainctl")  # the console script of this environment
    command = [str(cli), "run", str(recipe), "--store", str(store), *overrides]
    # The shipped recipe needs no extra task kinds; a test runner's plugin list (test-only
    # kinds importable from the repository root only) must not leak into the console script.
    env = {key: value for key, value in os.environ.items() if key != "COTRAINCTL_PLUGINS"}
    started = time.perf_counter()
    code = subprocess.call(command, cwd=ROOT, env=env)
    return code, time.perf_counter() - started


def store_figures(store: Path) -> dict[str, Any]:
    """Task time per kind, training steps/s and every evaluation's per-checkpoint results."""
    db = sqlite3.connect(store / "cotrain.db")
    kinds: dict[str, float] = defaultdict(float)
    for kind, started, ended in db.execute(
            "select t.kind, a.started_at, a.ended_at from attempts a join tasks t "
            "on a.task_id = t.id where a.ended_at is not null"):
        kinds[kind] += ended - started
    trains = []
    for params, started, ended, summary in db.execute(
            "select t.params, a.started_at, a.ended_at, t.summary from attempts a join tasks t "
            "on a.task_id = t.id where t.kind = 'train' and a.state = 'succeeded'"):
        steps = json.loads(params)["steps"]
        info = json.loads(summary or "{}")
        trains.append({"steps": steps, "seconds": ended - started,
                       "steps_per_s": steps / max(1e-9, ended - started),
                       "device": info.get("device"), "threads": info.get("torch_threads")})
    evals = [json.loads(summary) for (summary,) in db.execute(
        "select summary from tasks where kind = 'eval' and state = 'succeeded'")]
    return {"task_seconds": dict(kinds), "trains": trains, "evals": evals}


def _eval_params(store: Path) -> dict[str, Any]:
    db = sqlite3.connect(store / "cotrain.db")
    (params,) = next(db.execute("select params from tasks where kind = 'eval'"))
    return dict(json.loads(params))


def success_rows(evaluation: dict[str, Any]) -> list[tuple[str, int, int, float, float]]:
    """(checkpoint, successes, trials, rate, se) per checkpoint, in training order."""
    rows = []
    for checkpoint, entry in evaluation["per_checkpoint"].items():
        n, successes = int(entry["n"]), int(entry["successes"])
        rate = successes / n if n else float("nan")
        rows.append((checkpoint, successes, n, rate, math.sqrt(rate * (1 - rate) / n) if n
                     else float("nan")))
    return sorted(rows, key=lambda row: (not row[0].isdigit(), int(row[0]) if row[0].isdigit()
                                         else 0))


def print_figures(recipe: Path, code: int, wall_s: float, figures: dict[str, Any],
                  load: tuple[float, float]) -> bool:
    """Print the bench's table; True when the check's bar is met (the state check: the whole
    run within :data:`PASS_MINUTES`; the pixel check: training within
    :data:`PIXEL_TRAIN_MINUTES`)."""
    print(f"\nlearning check: {recipe.relative_to(ROOT) if recipe.is_relative_to(ROOT) else recipe}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}; load average before {load[0]:.2f}, after {load[1]:.2f}")
    print(f"exit code {code}; wall time {wall_s / 60:.1f} min")
    for kind, seconds in sorted(figures["task_seconds"].items()):
        print(f"  {kind:<8} task time {seconds:7.1f} s")
    for train in figures["trains"]:
        print(f"  train: {train['steps']} steps in {train['seconds']:.0f} s = "
              f"{train['steps_per_s']:.2f} steps/s on {train['device']} "
              f"({train['threads']} threads)")
    passed = False
    for evaluation in figures["evals"]:
        print("  checkpoint  successes  rate ± SE")
        for checkpoint, successes, n, rate, se in success_rows(evaluation):
            print(f"  {checkpoint:>10}  {successes:4d}/{n:<4d}  {rate:.3f} ± {se:.3f}")
        best = evaluation["per_checkpoint"][str(evaluation["best_checkpoint"])]
        rate = best["successes"] / best["n"]
        if recipe == PIXEL_CHECK:
            in_time = all(t["seconds"] <= PIXEL_TRAIN_MINUTES * 60 for t in figures["trains"])
        else:
            in_time = wall_s <= PASS_MINUTES * 60
        passed = rate >= PASS_RATE and best["n"] >= PASS_TRIALS and in_time and code == 0
    return passed


def baseline_rows(store: Path, evaluation: dict[str, Any], trials: int, env: str, seed: int,
                  time_limit_s: float) -> list[tuple[str, int, int]]:
    """(baseline, successes, trials) of the trivial policies on the check's own trials: the
    check's policy with untrained weights (its config and normalizer, fresh initialization at
    training seed 0) and a stand-still policy (the pusher holds where it starts)."""
    import torch

    from cotrainctl.evaluate.envs import SimEnvFactory
    from cotrainctl.evaluate.initial_conditions import evaluation_initial_conditions
    from cotrainctl.evaluate.protocol import RolloutConfig
    from cotrainctl.evaluate.rollout import TrialSpec, run_trials
    from cotrainctl.evaluate.scripted import HoldPolicy
    from cotrainctl.policy.registry import build_policy
    from cotrainctl.train.checkpoint import read_checkpoint

    torch.set_num_threads(1)  # as an evaluation task with one environment runs
    db = sqlite3.connect(store / "cotrain.db")
    (train_id,) = next(db.execute("select id from tasks where kind = 'train' and state = "
                                  "'succeeded'"))
    folder = store / "artifacts" / "train" / train_id / "checkpoints" / str(
        evaluation["best_checkpoint"])
    contents = read_checkpoint(folder)
    torch.manual_seed(0)
    untrained = build_policy(contents.config, contents.normalizer).eval()
    untrained.requires_grad_(False)
    image_size = getattr(contents.config, "image_size", 96)
    factory = SimEnvFactory(env=env, image_size=image_size, time_limit_s=time_limit_s,
                            render=bool(getattr(contents.config, "cameras", ())))
    specs = [TrialSpec(trial=i, initial_condition=ic) for i, ic in
             enumerate(evaluation_initial_conditions(env, seed, trials))]
    config = RolloutConfig(time_limit_s=time_limit_s)
    rows = []
    for name, policy in (("untrained", untrained),
                         ("stand-still", HoldPolicy(untrained.n_obs_steps))):
        results = run_trials(policy, factory, specs, config)
        rows.append((name, sum(r.success for r in results), len(results)))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--recipe", type=Path, default=STATE_CHECK)
    parser.add_argument("--store", type=Path, default=None,
                        help="store folder (default: a new temporary folder)")
    parser.add_argument("--device", choices=("recipe", "cuda"), default="recipe",
                        help="cuda: train (with bf16 autocast) and evaluate on the GPU; "
                             "default: what the recipe says")
    parser.add_argument("--baselines", action="store_true",
                        help="also evaluate the untrained and the stand-still policy on the "
                             "check's trials")
    parser.add_argument("--no-run", action="store_true",
                        help="read the figures of a store the check already ran in (--store)")
    parser.add_argument("overrides", nargs="*", help="recipe overrides, e.g. train.steps=2000")
    args = parser.parse_args()
    if args.device == "cuda":
        args.overrides = ["train.device=cuda", "train.bf16=true", "eval.device=cuda",
                          *args.overrides]
    store = args.store or Path(tempfile.mkdtemp(prefix="cotrainctl-check-"))
    load_before = os.getloadavg()[0]
    if args.no_run:
        if args.store is None:
            parser.error("--no-run reads an existing store: give --store")
        code, wall_s = 0, float("nan")
    else:
        code, wall_s = run_recipe(args.recipe.resolve(), store, args.overrides)
    figures = store_figures(store)
    passed = print_figures(args.recipe.resolve(), code, wall_s, figures,
                           (load_before, os.getloadavg()[0]))
    if args.baselines and figures["evals"]:
        evaluation = figures["evals"][0]
        trials = int(max(e["n"] for e in evaluation["per_checkpoint"].values()))
        params = _eval_params(store)
        print("  baseline     successes  rate ± SE   (the check's trials)")
        for name, successes, n in baseline_rows(store, evaluation, trials, params["env"],
                                                int(params["seed"]),
                                                float(params["time_limit_s"])):
            rate = successes / n
            print(f"  {name:<11}  {successes:4d}/{n:<4d}  {rate:.3f} ± "
                  f"{math.sqrt(rate * (1 - rate) / n):.3f}")
    if args.recipe.resolve() == STATE_CHECK:
        print(f"state check (>= {PASS_RATE:.0%} over >= {PASS_TRIALS} trials in "
              f"<= {PASS_MINUTES:.0f} min): {'PASS' if passed else 'FAIL'}")
    elif args.recipe.resolve() == PIXEL_CHECK:
        print(f"pixel check (>= {PASS_RATE:.0%} over >= {PASS_TRIALS} trials at the best "
              f"checkpoint, training <= {PIXEL_TRAIN_MINUTES:.0f} min): "
              f"{'PASS' if passed else 'FAIL'}")
    print(f"store: {store}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
