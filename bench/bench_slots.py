"""Slots vs threads: do two one-thread trainings on 2 cores finish sooner than two two-thread
trainings run one after the other?

A sweep trains many policies; on a machine of C cores the local runner can run C one-thread
trainings at once or fewer many-thread ones. This bench times both for a pair of real trainings
(the project's Trainer on synthetic episodes, in separate processes) and prints the sweep
throughput of each layout; ``runners/local.yaml`` ships the faster one as the default
(``overrides: train: {cpus: 1}``).

Usage: python bench/bench_slots.py [--presets tiny,state-small] [--steps 30] [--cores 2]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import Row, emit  # noqa: E402


def child(preset: str, threads: int, steps: int, root: Path) -> None:
    """One training of ``steps`` steps with ``threads`` torch threads (run in a subprocess)."""
    import torch

    torch.set_num_threads(threads)
    from cotrainctl.data.episodes import EpisodeDataset
    from cotrainctl.data.sequence import WindowData
    from cotrainctl.policy.config import PolicyConfig
    from cotrainctl.train.config import TrainerConfig
    from cotrainctl.train.trainer import TrainData, Trainer, data_keys
    try:
        from cotrainctl.testing.datasets import write_synthetic_dataset
    except ImportError:
        from cotrainctl.testing.datasets import write_synthetic_dataset

    state = preset.startswith("state-")
    name = preset.removeprefix("state-")
    config = (PolicyConfig.from_preset(name, observations="state") if state
              else PolicyConfig.from_preset(name))
    keys = data_keys(config)
    data = {}
    for role, seed, shift in (("target", 0, 0.0), ("sim", 1, 0.2)):
        path = write_synthetic_dataset(root / f"{role}.zarr", 8, length=60,
                                       image_size=config.image_size, seed=seed,
                                       domain_shift=shift)
        data[role] = WindowData.from_dataset(EpisodeDataset.open(path), keys)
    train = TrainerConfig(steps=10**6, batch_size=64, lr=1e-4, alpha=0.5, device="cpu")
    trainer = Trainer(config, train, TrainData(test=data["target"], target=data["target"],
                                               sim=data["sim"]), root / "work")
    trainer.train_step()  # warm-up, as the first step of any training
    start = time.perf_counter()
    for _ in range(steps):
        trainer.train_step()
    print(f"train_s={time.perf_counter() - start:.4f}", flush=True)


def _spawn(preset: str, threads: int, steps: int, root: Path) -> subprocess.Popen[bytes]:
    root.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen([sys.executable, __file__, "--child", preset, str(threads),
                             str(steps), str(root)], stdout=subprocess.PIPE)


def _wait(procs: list[subprocess.Popen[bytes]]) -> list[float]:
    """The training seconds (steps only) each process reports."""
    seconds = []
    for proc in procs:
        out, _ = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit(f"a training exited with {proc.returncode}")
        seconds += [float(line.split("=", 1)[1]) for line in out.decode().splitlines()
                    if line.startswith("train_s=")]
    return seconds


def layout_seconds(preset: str, steps: int, cores: int, tmp: Path, parallel: bool,
                   ) -> tuple[float, float]:
    """(wall seconds, training-step seconds) for ``cores`` trainings: all at once with one
    thread each (``parallel``) or one after another with ``cores`` threads each. The step
    seconds of parallel trainings are those of the slowest, of sequential ones their sum."""
    start = time.perf_counter()
    if parallel:
        steps_s = max(_wait([_spawn(preset, 1, steps, tmp / f"p{k}") for k in range(cores)]))
    else:
        steps_s = sum(_wait([_spawn(preset, cores, steps, tmp / f"s{k}")])[0]
                      for k in range(cores))
    return time.perf_counter() - start, steps_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="tiny,state-small")
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        preset, threads, steps, root = args.child
        child(preset, int(threads), int(steps), Path(root))
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for preset in args.presets.split(","):
            seq, par = [], []
            for r in range(args.repeats):  # alternate the layouts: load drifts cancel out
                root = Path(tmp) / f"{preset}{r}"
                seq.append(layout_seconds(preset, args.steps, args.cores, root, parallel=False))
                par.append(layout_seconds(preset, args.steps, args.cores, root, parallel=True))
            steps = args.cores * args.repeats * args.steps
            what = f"{preset}: {args.cores} trainings at once, 1 thread each"
            ref = f"one at a time, {args.cores} threads"
            rows.append(Row(what, ref, steps / sum(s for _, s in seq),
                            steps / sum(s for _, s in par), "sweep steps/s"))
            rows.append(Row(what + ", with process start", ref,
                            steps / sum(w for w, _ in seq), steps / sum(w for w, _ in par),
                            "sweep steps/s"))
    emit("slots", rows, notes=f"{args.repeats} alternating repeats per layout; each training "
         "includes its process start, data loading and one warm-up step.")


if __name__ == "__main__":
    main()
