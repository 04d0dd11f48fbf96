"""Training throughput per preset: real zarr loader vs in-memory synthetic tensors.

For each preset a synthetic episode store is written at the preset's image size, opened with
the real loader (zarr → memory → window sampler → mixture), and timed three ways:

* loader: drawing and gathering one mixed batch (what the data side costs per step);
* step (loader): a full optimizer step including the loader;
* step (tensors): the same step on one pre-made batch (no data loading at all).

Usage: python bench/bench_train.py [--presets tiny,small] [--batch-size 64] [--steps 5]
       [--device cpu|cuda|auto] [--bf16] [--compile] [--threads 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from cotrainctl.data.episodes import EpisodeDataset
from cotrainctl.data.sequence import WindowData
from cotrainctl.policy.config import PolicyConfig
from cotrainctl.train.config import TrainerConfig
from cotrainctl.train.synthetic import write_synthetic_dataset
from cotrainctl.train.trainer import TrainData, Trainer, data_keys


def build_trainer(preset: str, args: argparse.Namespace, root: Path) -> Trainer:
    config = PolicyConfig.from_preset(preset)
    keys = data_keys(config)
    data = {}
    for role, seed, shift in (("target", 0, 0.0), ("sim", 1, 0.2)):
        store = write_synthetic_dataset(root / f"{preset}-{role}.zarr", 8, length=60,
                                        image_size=config.image_size, seed=seed,
                                        domain_shift=shift)
        data[role] = WindowData.from_dataset(EpisodeDataset.open(store), keys)
    train = TrainerConfig(steps=10**6, batch_size=args.batch_size, lr=1e-4, alpha=0.5,
                          device=args.device, bf16=args.bf16, compile=args.compile)
    return Trainer(config, train, TrainData(test=data["target"], target=data["target"],
                                            sim=data["sim"]), root / f"{preset}-work")


def _sync(trainer: Trainer) -> None:
    if trainer.device.type == "cuda":
        torch.cuda.synchronize()


def time_loader(trainer: Trainer, repeats: int) -> float:
    start = time.perf_counter()
    for _ in range(repeats):
        trainer.next_batch()
    _sync(trainer)
    return (time.perf_counter() - start) / repeats


def time_steps_with_loader(trainer: Trainer, steps: int) -> tuple[float, float]:
    """Wall and process-CPU seconds per step (CPU time shows the cost on a busy machine)."""
    trainer.train_step()  # warm-up (allocations, compilation)
    _sync(trainer)
    start, cpu_start = time.perf_counter(), time.process_time()
    for _ in range(steps):
        trainer.train_step()
    _sync(trainer)
    return (time.perf_counter() - start) / steps, (time.process_time() - cpu_start) / steps


def time_steps_on_tensors(trainer: Trainer, steps: int) -> float:
    batch, domains = trainer.next_batch()

    def step() -> None:
        loss, _, _ = trainer._loss_fn(batch, domains)
        trainer.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        trainer.optimizer.step()
        trainer.ema.update(trainer.policy)

    step()
    _sync(trainer)
    start = time.perf_counter()
    for _ in range(steps):
        step()
    _sync(trainer)
    return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="tiny,small,paper")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--bf16", action="store_true")
    parser.add_argument("--compile", action="store_true")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for preset in args.presets.split(","):
            trainer = build_trainer(preset, args, Path(tmp))
            loader_s = time_loader(trainer, 20)
            with_loader, cpu_s = time_steps_with_loader(trainer, args.steps)
            on_tensors = time_steps_on_tensors(trainer, args.steps)
            rows.append((preset, trainer.policy_config.image_size, args.batch_size,
                         with_loader, args.batch_size / with_loader, on_tensors,
                         args.batch_size / on_tensors, loader_s * 1e3,
                         100 * loader_s / with_loader, cpu_s))
            device = trainer.device.type
    header = ("preset", "image", "batch", "step s (zarr)", "samples/s (zarr)", "step s (tensors)",
              "samples/s (tensors)", "loader ms", "loader %", "cpu s/step")
    print(f"device={device} bf16={args.bf16} compile={args.compile} threads={args.threads}")
    print(" | ".join(header))
    for row in rows:
        print(" | ".join([row[0], str(row[1]), str(row[2]), f"{row[3]:.3f}", f"{row[4]:.1f}",
                          f"{row[5]:.3f}", f"{row[6]:.1f}", f"{row[7]:.2f}", f"{row[8]:.2f}",
                          f"{row[9]:.3f}"]))


if __name__ == "__main__":
    main()
