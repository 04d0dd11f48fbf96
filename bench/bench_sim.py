"""Simulation and demonstration figures, per core.

    python bench/bench_sim.py            # 100 planner ICs, 10 teleop demos (≈ 4 min on 2 cores)
    python bench/bench_sim.py --quick    # 20 planner ICs, 3 teleop demos

Prints: planner success over seeded initial conditions and demos per minute (with rendering),
teleop-model demos per minute on the target physics, rendered frames per second through the
env API versus raw Drake rendering of the same scene, and mean episode length / pusher path
length of planner and teleop demos (the action gap).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402
from _common import Row, emit  # noqa: E402

from cotrainctl.experts.generate import episode_initial_condition, make_expert, run_expert  # noqa: E402
from cotrainctl.sim.env import PushTEnv  # noqa: E402
from cotrainctl.sim.initial_conditions import InitialCondition, sample_initial_conditions  # noqa: E402
from cotrainctl.sim.scene import CAMERA_NAMES  # noqa: E402


def planner_success(n: int) -> tuple[float, float]:
    """Success rate over n seeded ICs (planning without rendering) and seconds per IC."""
    env = PushTEnv("sim", render=False)
    start = time.perf_counter()
    ok = 0
    for k, ic in enumerate(sample_initial_conditions(0, n)):
        _, outcome = run_expert(env, make_expert("planner"), ic, np.random.default_rng(k),
                                record=False)
        ok += outcome.success
    return ok / n, (time.perf_counter() - start) / n


def demos(env_name: str, expert: str, n: int, image_size: int) -> dict[str, float]:
    """Recorded demos (with rendering) as the datagen task makes them."""
    env = PushTEnv(env_name, image_size=image_size, render=True)
    lengths, paths, kept, tried = [], [], 0, 0
    start = time.perf_counter()
    g = 0
    while kept < n:
        rng = np.random.default_rng([1, g])
        g += 1
        tried += 1
        arrays, outcome = run_expert(env, make_expert(expert), episode_initial_condition(
            env.scenario, rng), rng)
        if arrays is None:
            continue
        kept += 1
        lengths.append(outcome.steps)
        paths.append(outcome.path_length_m)
    elapsed = time.perf_counter() - start
    return {"per_min": 60 * kept / elapsed, "length": float(np.mean(lengths)),
            "path": float(np.mean(paths)), "success": kept / tried}


def render_rates(image_size: int, steps: int = 100, rounds: int = 5) -> tuple[float, float]:
    """Camera frames per second: env.step with rendering vs raw Drake on the same diagram.

    Rounds alternate between the two and the best round of each counts, so that load from
    other processes on the machine does not bias the ratio.
    """
    env = PushTEnv("sim", image_size=image_size, render=True)
    env.reset(InitialCondition((0.587, -0.0355, 0.4), (0.45, 0.15)))
    scene = env._scene_for(env.shape)
    slider = np.array([0.587, -0.0355, 0.4])

    def pusher(k: int) -> np.ndarray:
        return np.array([0.45 + 0.1 * np.sin(k / 20), 0.15 + 0.05 * np.cos(k / 20)])

    env_best = raw_best = 0.0
    for _ in range(rounds):
        start = time.perf_counter()
        for k in range(steps):
            env.step(pusher(k))
        env_best = max(env_best, 2 * steps / (time.perf_counter() - start))
        start = time.perf_counter()
        for k in range(steps):
            scene.set_state(slider, pusher(k))
            for name in CAMERA_NAMES:
                scene.render(name)
        raw_best = max(raw_best, 2 * steps / (time.perf_counter() - start))
    return env_best, raw_best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--image-size", type=int, default=96)
    args = parser.parse_args()
    n_plan, n_demo, n_teleop = (20, 3, 3) if args.quick else (100, 10, 10)
    size = args.image_size

    success, plan_s = planner_success(n_plan)
    planner = demos("sim", "planner", n_demo, size)
    teleop = demos("target", "teleop", n_teleop, size)
    env_fps, raw_fps = render_rates(size)

    figures = [
        ("planner success, seeded ICs", f"{success:.0%} of {n_plan}", "target ≥ 95%"),
        ("planner planning time per IC", f"{plan_s:.2f} s", "no rendering"),
        (f"planner demos per minute ({size}px)", f"{planner['per_min']:.1f}", "sim physics"),
        (f"teleop demos per minute ({size}px)", f"{teleop['per_min']:.1f}", "target physics"),
        ("teleop model success", f"{teleop['success']:.0%}", "failures rejected"),
        ("planner mean episode length", f"{planner['length']:.0f} steps "
         f"({planner['length'] / 10:.1f} s)", ""),
        ("teleop mean episode length", f"{teleop['length']:.0f} steps "
         f"({teleop['length'] / 10:.1f} s)", ""),
        ("planner mean pusher path", f"{planner['path']:.2f} m", ""),
        ("teleop mean pusher path", f"{teleop['path']:.2f} m", ""),
    ]
    width = max(len(r[0]) for r in figures)
    notes = "\n".join(f"- {name}: {value}" + (f" ({note})" if note else "")
                      for name, value, note in figures)
    rows = [Row(f"frames/s through the env API ({size}px, 2 cameras per step)",
                "raw Drake rendering of the same diagram", raw_fps, env_fps, "frames/s")]
    print(f"{'figure':<{width}}  {'value':>18}  note")
    for name, value, note in figures:
        print(f"{name:<{width}}  {value:>18}  {note}")
    emit("sim", rows, notes=f"Simulation figures of the same run ({n_plan} planner ICs, "
         f"{n_demo} planner and {n_teleop} teleop demos; target env/raw ≥ 0.80):\n" + notes)

if __name__ == "__main__":
    main()
