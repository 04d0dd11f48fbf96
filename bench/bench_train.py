"""Training and inference speed of cotrainctl's policy against a plain-torch replica, in one run.

Each configuration builds cotrainctl's :class:`~cotrainctl.train.trainer.Trainer` (its start-up
tuning included) on synthetic episodes and the replica of ``bench/_replica.py`` (the same
architecture written the textbook way), then alternates A/B ``--rounds`` times:

* training samples/s — cotrainctl's ``Trainer.optimizer_step`` *including* its in-memory
  loader and crops, the replica's step on one pre-made batch (no loading at all);
* DDIM-10 latency of one observation — cotrainctl's EMA policy (``predict_action``, what the
  offline metrics and rollouts call) and, separately, a copy tuned for inference at batch 1.

Configurations: ``paper96`` (2 cameras 96² cropped to 84², ResNet18-GN width 64, U-Net 256/512/
1024, batch 64), ``paper64`` (the same at 64² / crop 56), ``state-check`` (the state policy of
``recipes/checks/state_learning.yaml``: U-Net 32/64/128, batch 128) and ``state-paper`` (state
policy, U-Net 256/512/1024, batch 64).

Usage: python bench/bench_train.py [--configs paper96,paper64,state-check,state-paper]
       [--rounds 3] [--threads 2]
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from _common import Row, emit, run_configs  # noqa: E402
from _replica import ReplicaPolicy, ReplicaTrainer  # noqa: E402

from cotrainctl.data.episodes import EpisodeDataset  # noqa: E402
from cotrainctl.data.sequence import WindowData  # noqa: E402
from cotrainctl.policy.config import PolicyConfig  # noqa: E402
from cotrainctl.testing.datasets import write_synthetic_dataset  # noqa: E402
from cotrainctl.train.config import TrainerConfig  # noqa: E402
from cotrainctl.train.trainer import TrainData, Trainer, data_keys  # noqa: E402


@dataclass(frozen=True)
class Setup:
    """One benchmarked configuration."""

    label: str
    policy: PolicyConfig
    batch_size: int


def setups() -> dict[str, Setup]:
    return {
        "paper96": Setup("2 cams 96² crop 84, width 64, U-Net 256/512/1024, batch 64",
                         PolicyConfig.from_preset("paper", image_size=96), 64),
        "paper64": Setup("2 cams 64² crop 56, width 64, U-Net 256/512/1024, batch 64",
                         PolicyConfig.from_preset("paper", image_size=64), 64),
        "state-check": Setup("state policy, U-Net 32/64/128, batch 128",
                             PolicyConfig.from_preset("tiny", observations="state",
                                                      down_dims=(32, 64, 128)), 128),
        "state-paper": Setup("state policy, U-Net 256/512/1024, batch 64",
                             PolicyConfig.from_preset("paper", observations="state"), 64),
    }


def build_trainer(setup: Setup, root: Path) -> tuple[Trainer, float]:
    """cotrainctl's trainer on synthetic episodes, and its construction time (tuning included)."""
    config = setup.policy
    size = config.image_size if config.cameras else 8
    store = write_synthetic_dataset(root / "episodes.zarr", 6, length=60, image_size=size)
    windows = WindowData.from_dataset(EpisodeDataset.open(store), data_keys(config))
    train = TrainerConfig(steps=10**6, batch_size=setup.batch_size, lr=1e-4, device="cpu")
    start = time.perf_counter()
    trainer = Trainer(config, train, TrainData(test=windows, target=windows), root / "work")
    return trainer, time.perf_counter() - start


def build_replica(config: PolicyConfig) -> ReplicaPolicy:
    lowdim = {"state": 3, "target": 3, **({"slider": 4} if config.uses_state else {})}
    return ReplicaPolicy(cameras=config.cameras, width=config.resnet_width,
                         keypoints=config.keypoints, crop=config.crop_size, lowdim=lowdim,
                         n_obs_steps=config.n_obs_steps, horizon=config.horizon,
                         action_dim=config.action_dim, down_dims=config.down_dims,
                         step_embed=config.diffusion_step_embed_dim,
                         kernel=config.kernel_size, groups=config.n_groups)


def replica_batch(batch: dict[str, torch.Tensor], config: PolicyConfig
                  ) -> dict[str, torch.Tensor]:
    """The replica's inputs from one of cotrainctl's batches (slider θ as cos, sin)."""
    out = {k: batch[k] for k in ("state", "target", "action", *config.cameras)}
    if config.uses_state:
        slider = batch["slider_state"].float()
        out["slider"] = torch.cat([slider[..., :2], slider[..., 2:].cos(), slider[..., 2:].sin()],
                                  dim=-1)
    return out


def alternate(a: Callable[[], object], b: Callable[[], object], rounds: int
              ) -> tuple[list[float], list[float]]:
    """Seconds per call of ``a`` and ``b``, alternating (one warm-up call each first)."""
    a()
    b()
    times_a, times_b = [], []
    for _ in range(rounds):
        for fn, times in ((a, times_a), (b, times_b)):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
    return times_a, times_b


def latency_rows(trainer: Trainer, one: dict[str, np.ndarray], reference: Callable[[], object],
                 reference_label: str, label: str, rounds: int, extra: dict[str, object],
                 ) -> list[Row]:
    """DDIM-10 latency of one observation against ``reference``, taking turns: the trainer's
    EMA policy (what the offline metrics and rollouts call), then a copy tuned for batch 1."""
    ema = trainer.ema.averaged.eval()
    tuned = copy.deepcopy(ema)
    tuned.tune(1, training=False, mode="measure", min_work=0, budget_s=None)  # every shape
    generator = torch.Generator()
    rows = []
    for what, policy in (("1 observation", ema), ("tuned for batch 1", tuned)):
        ours, theirs = alternate(
            lambda policy=policy: policy.predict_action(one, generator=generator), reference,
            rounds + 2)
        rows.append(Row(f"DDIM-10 latency, {what}, {label}", reference_label,
                        1e3 * statistics.median(theirs), 1e3 * statistics.median(ours), "ms",
                        higher_is_better=False,
                        extra={**extra, "ours_s": ours, "reference_s": theirs}))
    return rows


def bench_setup(name: str, setup: Setup, rounds: int) -> tuple[list[Row], str]:
    with tempfile.TemporaryDirectory() as tmp:
        trainer, startup_s = build_trainer(setup, Path(tmp))
        config = trainer.policy_config
        torch.manual_seed(0)
        replica = ReplicaTrainer(build_replica(config))
        batch, _ = trainer.next_batch()
        plain_batch = replica_batch(batch, config)
        ours, theirs = alternate(trainer.optimizer_step, lambda: replica.step(plain_batch),
                                 rounds)
        b = setup.batch_size
        rows = [Row(f"training samples/s, {setup.label}", "plain-torch replica",
                    b / statistics.median(theirs), b / statistics.median(ours), "samples/s",
                    extra={"config": name, "ours_s": ours, "replica_s": theirs})]
        keys = data_keys(config)
        one = trainer.test_windows.sample(np.array([0]), keys)
        one_plain = replica_batch({k: torch.from_numpy(v) for k, v in one.items()}, config)
        rows += latency_rows(trainer, one, lambda: replica.ema.predict(one_plain),
                             "plain-torch replica", setup.label, rounds,
                             {"config": name})
        chosen = trainer.tuning
        summary = {option: sum(1 for c in chosen.values() if c == option)
                   for option in sorted(set(chosen.values()))}
        note = (f"{name}: trainer start-up {startup_s:.1f} s (tuning included; "
                f"{startup_s / statistics.median(rows[0].extra['ours_s']):.1f} steps); "
                f"layer choices {summary}")
        return rows, note


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="paper96,paper64,state-check,state-paper")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows, notes = run_configs(parser, args.configs, setups(), bench_setup, args.rounds)
    emit("train", rows, "\n".join(notes + [
        "cotrainctl's training step includes drawing and cropping its batch from memory; the "
        "replica's reuses one pre-made batch. Values are medians of alternating rounds."]))


if __name__ == "__main__":
    main()
