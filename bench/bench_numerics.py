"""The fast training step learns what the plain step learns: loss curves over hundreds of steps.

Three trainings of the same policy (``--policy state``: the quickstart's state policy;
``pixels``: the tiny pixel policy at 64², whose ResNet stages have memory-format choices) on the
same synthetic episodes, in one run:

* **fast** — the trainer's own step, every tunable layer set to its non-default kernel (the
  channels-last / im2col choices start-up tuning may make), fused AdamW, the one-lerp EMA;
* **plain** — the same trainer (same seed: the same initial weights, batches, noise and crops)
  stepped by the textbook step of :mod:`cotrainctl.testing.reference_step`: default kernels,
  per-tensor AdamW, an EMA loop;
* **other seed** — the fast step with training seed 1: how far two curves of the *same* code
  lie apart from the seed alone, the noise the first gap is judged against.

The gap of two curves is the mean absolute difference of their moving means (``--window``
steps), relative to the plain curve's mean. The row's ratio is (seed gap) / (fast–plain gap):
above 1 the fast and plain curves agree more closely than two seeds do.

    python bench/bench_numerics.py [--policy state|pixels] [--steps 500] [--window 50]
        [--threads 2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from _common import Row, emit  # noqa: E402

from cotrainctl.data.episodes import EpisodeDataset  # noqa: E402
from cotrainctl.data.sequence import WindowData  # noqa: E402
from cotrainctl.policy import tuning  # noqa: E402
from cotrainctl.policy.config import PolicyConfig  # noqa: E402
from cotrainctl.testing.datasets import write_synthetic_dataset  # noqa: E402
from cotrainctl.testing.reference_step import plain_steps  # noqa: E402
from cotrainctl.train.config import TrainerConfig  # noqa: E402
from cotrainctl.train.trainer import TrainData, Trainer, data_keys  # noqa: E402

POLICIES = {
    "state": "the quickstart's state policy (tiny, U-Net 32/64/128)",
    "pixels": "the tiny pixel policy at 64² (2 cameras, ResNet18-GN)",
}


def policy_config(policy: str) -> PolicyConfig:
    if policy == "state":
        return PolicyConfig.from_preset("tiny", observations="state", down_dims=(32, 64, 128))
    return PolicyConfig.from_preset("tiny", image_size=64)


def trainer(root: Path, steps: int, seed: int, policy: str) -> Trainer:
    """``policy`` (:data:`POLICIES`) at batch 64 on synthetic episodes."""
    config = policy_config(policy)
    store = root / "episodes.zarr"
    if not store.exists():
        size = config.image_size if config.cameras else 8
        write_synthetic_dataset(store, 6, length=60, image_size=size)
    windows = WindowData.from_dataset(EpisodeDataset.open(store), data_keys(config))
    train = TrainerConfig(steps=steps, batch_size=64, lr=1e-3, warmup_steps=50, device="cpu",
                          seed=seed, tune=False)
    return Trainer(config, train, TrainData(test=windows, target=windows),
                   root / f"work-{seed}-{time.monotonic_ns()}")


def alternatives(run: Trainer) -> dict[str, int]:
    """Set every tunable layer to its non-default kernel; how many layers got each."""
    chosen = {name: layer.options[1] for name, layer in tuning.tunables(run.policy)}
    tuning.apply(run.policy, chosen)
    return {option: list(chosen.values()).count(option) for option in sorted(set(chosen.values()))}


def fast_steps(run: Trainer, steps: int) -> list[float]:
    """The trainer's own step with every tunable layer on its alternative kernel."""
    alternatives(run)
    return [float(run.optimizer_step()) for _ in range(steps)]


def smooth(curve: list[float], window: int) -> np.ndarray:
    values = np.asarray(curve, dtype=float)
    return np.convolve(values, np.ones(window) / window, mode="valid")


def gap(a: list[float], b: list[float], window: int) -> float:
    """Mean |moving mean of a − moving mean of b|, relative to b's mean."""
    sa, sb = smooth(a, window), smooth(b, window)
    return float(np.mean(np.abs(sa - sb)) / np.mean(sb))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--window", type=int, default=50)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--policy", choices=sorted(POLICIES), default="state")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        started = time.perf_counter()
        first = trainer(root, args.steps, 0, args.policy)
        switched = alternatives(first)
        fast = [float(first.optimizer_step()) for _ in range(args.steps)]
        plain = plain_steps(trainer(root, args.steps, 0, args.policy), args.steps)
        other = fast_steps(trainer(root, args.steps, 1, args.policy), args.steps)
        took = time.perf_counter() - started
    fast_plain, seeds = gap(fast, plain, args.window), gap(other, plain, args.window)
    tail = slice(-args.window, None)
    rows = [
        Row(f"{args.policy} policy: loss-curve gap over {args.steps} steps (moving mean of "
            f"{args.window}), fast vs plain step", "the gap between training seeds 0 and 1", seeds, fast_plain,
            "relative", higher_is_better=False,
            extra={"fast": fast, "plain": plain, "other_seed": other}),
        Row(f"{args.policy} policy: mean loss of the last {args.window} steps, fast step",
            "plain step",
            float(np.mean(plain[tail])), float(np.mean(fast[tail])), "loss",
            higher_is_better=False),
    ]
    emit("numerics" + ("" if args.policy == "state" else f"_{args.policy}"), rows,
         f"{POLICIES[args.policy]}, batch 64, lr 1e-3, synthetic episodes, seeds "
         f"0 (fast, plain) and 1 (other seed), {args.threads} threads; {took:.0f} s for the "
         f"three trainings; layers switched to their alternative kernel per fast run: "
         f"{switched}. A ratio above 1 in the first row: the fast and plain curves lie "
         "closer together than the curves of two seeds.")


if __name__ == "__main__":
    main()
