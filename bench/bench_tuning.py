"""The start-up kernel tuning's cost: the tuner against the one it replaced, in one run.

The tuner before timed every tunable (layer, shape) — one warm-up and three alternating
forward + backward runs per option, whatever the shape's size — and on a loaded machine, where
a run with two threads waits a scheduler slice for its second thread, that cost seconds per
shape (27.8 s at the first start of a pixel quickstart training). Today's
(:func:`cotrainctl.policy.tuning.tune`'s defaults) times only shapes with at least
``MIN_TIMED_WORK`` multiply-adds, largest first, drops an option once it is ``DROP`` slower
than the leader, and stops after ``BUDGET_S`` seconds. The old one is the same function with
``rounds=3, drop=inf, min_work=0, budget_s=None``.

Per configuration, ``--rounds`` times in alternation after one warm-up call of each: the
first-start tuning of a fresh policy (no disk cache, empty process cache) by each tuner and
with ``COTRAINCTL_TUNING=defaults`` (no timing), then the forward + backward step of the
policy's loss with each tuner's choices (so that the cheaper tuning is seen not to cost
training speed).

Configurations: ``state-qs`` (the policy of recipes/quickstart.yaml: state, U-Net 32/64/128,
batch 64, one thread as its training task asks), ``pixel-qs`` (recipes/quickstart_pixels.yaml:
two 64² cameras, convnet, U-Net 32/64/128, batch 128, two threads), ``tiny-resnet`` (the tiny
pixel preset: ResNet18s width 16, 48² crop 42, batch 64, two threads).

Usage: python bench/bench_tuning.py [--configs state-qs,pixel-qs] [--rounds 3]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ["COTRAINCTL_TUNING_CACHE"] = ""  # every tuning is a first start: no disk cache

import numpy as np  # noqa: E402
import torch  # noqa: E402
from _common import Row, emit, run_configs  # noqa: E402

from cotrainctl.data.normalizer import Normalizer  # noqa: E402
from cotrainctl.policy import tuning  # noqa: E402
from cotrainctl.policy.config import PolicyConfig  # noqa: E402
from cotrainctl.policy.model import DiffusionPolicy  # noqa: E402

#: the tuner before: every shape, three alternating repeats per option, no racing, no budget
BEFORE = {"rounds": 3, "drop": math.inf, "min_work": 0, "budget_s": None}


@dataclass(frozen=True)
class Setup:
    """One benchmarked configuration."""

    label: str
    policy: PolicyConfig
    batch_size: int
    threads: int


def setups() -> dict[str, Setup]:
    return {
        "state-qs": Setup("quickstart state policy, U-Net 32/64/128, batch 64, 1 thread",
                          PolicyConfig.from_preset("tiny", observations="state",
                                                   down_dims=(32, 64, 128)), 64, 1),
        "pixel-qs": Setup("pixel quickstart policy, 2 cams 64² convnet, U-Net 32/64/128, "
                          "batch 128, 2 threads",
                          PolicyConfig.from_preset("tiny", image_size=64, encoder="convnet",
                                                   crop_size=64, down_dims=(32, 64, 128),
                                                   slider_aux_weight=1.0), 128, 2),
        "tiny-resnet": Setup("tiny pixel preset, 2 cams ResNet18 width 16, 48² crop 42, "
                             "batch 64, 2 threads", PolicyConfig.from_preset("tiny"), 64, 2),
    }


def normalizer() -> Normalizer:
    rng = np.random.default_rng(0)
    dims = {"state": 3, "target": 3, "action": 2, "slider_state": 3}
    return Normalizer.fit([{key: rng.uniform(0, 1, (64, d)) for key, d in dims.items()}],
                          list(dims))


def first_start(setup: Setup, *, before: bool = False, **options: object
                ) -> tuple[float, DiffusionPolicy]:
    """Seconds of one tuning of a fresh policy with nothing cached, and the policy. The tuner
    before (``before``) records the layer shapes on the whole batch and times as
    :data:`BEFORE`; today's records them on one sample (``DiffusionPolicy.tune``)."""
    tuning._CACHE.clear()
    torch.manual_seed(0)
    policy = DiffusionPolicy(setup.policy, normalizer()).train()
    start = time.perf_counter()
    if before:
        batch = policy.sample_batch(setup.batch_size)
        code_dim = setup.policy.domain_code_dim

        def forward() -> None:
            embedding = policy.embed(batch, torch.Generator().manual_seed(0))
            code = torch.zeros(setup.batch_size, code_dim)
            cond = policy.conditioning(embedding, code if code_dim else None)
            policy.training_loss(batch, cond, torch.Generator().manual_seed(0))

        tuning.tune(policy, forward, device=torch.device("cpu"), mode="measure",
                    **BEFORE)  # type: ignore[arg-type]
    else:
        policy.tune(setup.batch_size, mode=options.get("mode", "measure"))
    return time.perf_counter() - start, policy


def step_function(policy: DiffusionPolicy, batch_size: int) -> Callable[[], None]:
    """One forward + backward of the denoising loss on zero inputs."""
    batch = policy.sample_batch(batch_size)
    code_dim = policy.config.domain_code_dim

    def step() -> None:
        policy.zero_grad(set_to_none=True)
        embedding = policy.embed(batch, torch.Generator().manual_seed(0))
        code = torch.zeros(batch_size, code_dim)
        cond = policy.conditioning(embedding, code if code_dim else None)
        policy.training_loss(batch, cond, torch.Generator().manual_seed(0)).mean().backward()

    return step


def alternate(first: Callable[[], None], second: Callable[[], None], repeats: int = 5
              ) -> tuple[float, float]:
    """The best seconds of each of two functions, run in alternation ``repeats`` times."""
    best = [math.inf, math.inf]
    for _ in range(repeats):
        for index, fn in enumerate((first, second)):
            start = time.perf_counter()
            fn()
            best[index] = min(best[index], time.perf_counter() - start)
    return best[0], best[1]


def bench_setup(name: str, setup: Setup, rounds: int) -> tuple[list[Row], str]:
    torch.set_num_threads(setup.threads)
    first_start(setup)  # warm-up of the process: allocator, oneDNN, autograd
    first_start(setup, before=True)
    old_s, new_s, guess_s, old_step, new_step = [], [], [], [], []
    for _ in range(rounds):
        t_old, old = first_start(setup, before=True)
        t_new, new = first_start(setup)
        t_guess, _ = first_start(setup, mode="defaults")
        old_s.append(t_old)
        new_s.append(t_new)
        guess_s.append(t_guess)
        old_run = step_function(old, setup.batch_size)
        new_run = step_function(new, setup.batch_size)
        old_run()
        new_run()
        step_old, step_new = alternate(old_run, new_run)
        old_step.append(step_old)
        new_step.append(step_new)
    before = "tuner before (3 repeats, every shape)"
    rows = [
        Row(f"first-start tuning, {setup.label}", before, statistics.median(old_s),
            statistics.median(new_s), "s", higher_is_better=False,
            extra={"config": name, "old_s": old_s, "new_s": new_s}),
        Row(f"first-start tuning with COTRAINCTL_TUNING=defaults, {setup.label}", before,
            statistics.median(old_s), statistics.median(guess_s), "s", higher_is_better=False,
            extra={"config": name, "defaults_s": guess_s}),
        Row(f"forward + backward with the tuner's choices, {setup.label}",
            "the choices of the tuner before", 1e3 * statistics.median(old_step),
            1e3 * statistics.median(new_step), "ms", higher_is_better=False,
            extra={"config": name, "old_step_s": old_step, "new_step_s": new_step}),
    ]
    note = (f"{name}: {len(tuning.choices(new))} tunable layers, {len(tuning._CACHE)} "
            f"distinct shapes; first starts (s) before {_fmt(old_s)}, now {_fmt(new_s)}, "
            f"defaults {_fmt(guess_s)}")
    return rows, note


def _fmt(values: list[float]) -> str:
    return ", ".join(f"{v:.2f}" for v in values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="state-qs,pixel-qs")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    rows, notes = run_configs(parser, args.configs, setups(), bench_setup, args.rounds)
    emit("tuning", rows, "\n".join(notes + [
        f"CPU {tuning.cpu_model()}, torch {torch.__version__}; rounds alternate the tuners "
        "after one warm-up tuning each; values are medians of the rounds; a round's step time is the best "
        "of 5 alternating runs of the two policies."]))


if __name__ == "__main__":
    main()
