"""The trainer's process keeps the memory a step frees (glibc), so large activations are not
page-faulted in again at every step; ``$COTRAINCTL_MALLOC=system`` keeps glibc's defaults.

Each check runs in a fresh interpreter: the setting is process-wide and cannot be undone, and
the page faults are counted by the kernel (``ru_minflt``), not timed."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from cotrainctl.errors import UsageError
from cotrainctl.train import memory

glibc_only = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
    reason="the allocator setting is glibc's")

#: allocate, touch and free a 64 MB tensor (above glibc's own largest mmap threshold) five times
#: after ten warm-up rounds (the heap's first free blocks are a little short of an aligned
#: request; after a few rounds they have merged); print the minor page faults of the five
SCRIPT = textwrap.dedent("""
    import resource, sys
    import torch
    from cotrainctl.train import memory
    if sys.argv[1] == "old-glibc":  # glibc <= 2.34 refuses an mmap threshold above 32 MiB
        real = memory._glibc
        class OldGlibc:
            def __init__(self, libc):
                self.libc = libc
            def mallopt(self, parameter, value):
                if parameter == memory.M_MMAP_THRESHOLD and value > 32 << 20:
                    return 0
                return self.libc.mallopt(parameter, value)
        memory._glibc = lambda: OldGlibc(real())
    print("untouched" if sys.argv[1] == "none" else memory.retain_freed_memory())
    def faults():
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(10):
        torch.ones(1 << 24)
    before = faults()
    for _ in range(5):
        block = torch.ones(1 << 24)  # 64 MB, every page written
        del block
    print(faults() - before)
""")
#: faults of five 64 MB blocks at the least: one per 2 MB huge page (where transparent huge
#: pages are always on), 90 % of them
FIVE_BLOCKS_MIN_FAULTS = int(0.9 * 5 * (64 << 20) / (2 << 20))


def clean_env(**values: str) -> dict[str, str]:
    """This environment without the allocator settings a user may have exported."""
    env = {key: value for key, value in os.environ.items()
           if key not in (memory.MODE_ENV, "GLIBC_TUNABLES", "LD_PRELOAD")
           and not key.startswith("MALLOC_")}
    return {**env, **values}


def run_script(mode: str, **env: str) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True,
                         env=clean_env(**env), check=True).stdout.split()
    return out[0], int(out[1])


@glibc_only
def test_retained_memory_is_reused_where_glibc_faults_it_in_afresh() -> None:
    said, faults_default = run_script("none")
    assert said == "untouched"
    if faults_default == 0:
        pytest.skip("this kernel counts no minor page faults (ru_minflt)")
    assert faults_default >= FIVE_BLOCKS_MIN_FAULTS  # every block faulted in again
    said, faults_retained = run_script("apply")
    assert said == "retained"
    assert faults_retained * 20 <= faults_default
    # where glibc refuses the 1 GiB threshold, no block is mapped on its own: the same reuse
    said, faults_old_glibc = run_script("old-glibc")
    assert said == "retained"
    assert faults_old_glibc * 20 <= faults_default
    said, faults_system = run_script("apply", COTRAINCTL_MALLOC="system")
    assert said == "system"
    assert faults_system >= FIVE_BLOCKS_MIN_FAULTS


#: retain, keep a freed 256 MB block in the heap, then give it back; print resident MB
RELEASE_SCRIPT = textwrap.dedent("""
    import resource
    import torch
    from cotrainctl.train.memory import release_freed_memory, retain_freed_memory
    def resident_mb():
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * resource.getpagesize() / 2**20
    print(retain_freed_memory())
    base = resident_mb()
    block = torch.ones(1 << 26)  # 256 MB
    del block
    kept = resident_mb()
    print(kept - base, release_freed_memory(), kept - resident_mb())
""")


@glibc_only
def test_released_memory_goes_back_to_the_kernel() -> None:
    out = subprocess.run([sys.executable, "-c", RELEASE_SCRIPT], capture_output=True,
                         text=True, env=clean_env(), check=True).stdout.split()
    assert out[0] == "retained"
    kept, released, given_back = float(out[1]), out[2], float(out[3])
    assert kept > 200  # the freed block stayed resident
    assert released == "True" and given_back > 200


def test_an_unknown_mode_is_refused_with_the_value_and_the_choices(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(memory.MODE_ENV, "jemalloc")
    with pytest.raises(UsageError, match=r"COTRAINCTL_MALLOC must be one of retain, system; "
                                         r"got 'jemalloc'"):
        memory.malloc_mode()


class RefusingLibc:
    """A C library whose ``mallopt`` refuses everything and that must never be trimmed."""

    def mallopt(self, parameter: int, value: int) -> int:
        return 0

    def malloc_trim(self, pad: int) -> int:
        raise AssertionError("malloc_trim called where nothing was retained")


def test_nothing_is_changed_or_released_where_glibc_cannot_keep_memory(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(memory.MODE_ENV, raising=False)
    monkeypatch.setattr(memory, "_applied", None)
    monkeypatch.setattr(memory, "_glibc", lambda: None)  # not glibc, or another allocator
    assert memory.retain_freed_memory() == "unavailable"
    assert memory.allocator_state() == "unavailable"
    monkeypatch.setattr(memory, "_glibc", RefusingLibc)
    assert memory.release_freed_memory() is False  # not retained: malloc_trim is not called
    monkeypatch.setattr(memory, "_applied", None)
    assert memory.retain_freed_memory() == "unavailable"  # every mallopt refused
    monkeypatch.setattr(memory, "_applied", None)
    monkeypatch.setenv(memory.MODE_ENV, "system")
    assert memory.retain_freed_memory() == "system" and memory.allocator_state() == "system"
    assert memory.release_freed_memory() is False


def test_an_allocator_loaded_in_glibcs_place_is_recognized(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    maps = tmp_path / "maps"
    maps.write_text("7f00-7f01 r-xp 0 08:01 1 /usr/lib/x86_64-linux-gnu/libc.so.6\n")
    monkeypatch.delenv("LD_PRELOAD", raising=False)
    assert memory._other_allocator(maps) is None
    monkeypatch.setenv("LD_PRELOAD", "/usr/lib/x86_64-linux-gnu/libjemalloc.so.2")
    assert memory._other_allocator(maps) == "jemalloc"
    monkeypatch.delenv("LD_PRELOAD")
    maps.write_text("7f00-7f01 r-xp 0 08:01 1 /usr/lib/libtcmalloc_minimal.so.4\n")
    assert memory._other_allocator(maps) == "tcmalloc"
    assert memory._other_allocator(tmp_path / "absent") is None


#: three training steps of a tiny pixel policy on synthetic episodes (default kernels, one
#: thread); prints the allocator setting and the losses exactly
TRAIN_SCRIPT = textwrap.dedent("""
    import sys
    from pathlib import Path
    import torch
    torch.set_num_threads(1)
    from cotrainctl.data.episodes import EpisodeDataset
    from cotrainctl.data.sequence import WindowData
    from cotrainctl.policy.config import PolicyConfig
    from cotrainctl.testing.datasets import write_synthetic_dataset
    from cotrainctl.train.config import TrainerConfig
    from cotrainctl.train.trainer import TrainData, Trainer, data_keys
    root = Path(sys.argv[1])
    config = PolicyConfig.from_preset("tiny", image_size=40, down_dims=(32, 64), keypoints=8,
                                      diffusion_step_embed_dim=32)
    store = write_synthetic_dataset(root / "episodes.zarr", 2, image_size=40, seed=0)
    windows = WindowData.from_dataset(EpisodeDataset.open(store), data_keys(config))
    train = TrainerConfig(steps=3, batch_size=8, lr=1e-3, device="cpu", tune=False,
                          checkpoints=1)
    trainer = Trainer(config, train, TrainData(test=windows, target=windows), root / "work")
    losses = [float(trainer.optimizer_step()) for _ in range(3)]
    print(trainer.allocator, *[loss.hex() for loss in losses])
""")


@glibc_only
def test_retaining_memory_changes_no_number_of_a_training(tmp_path: Path) -> None:
    runs = {}
    for mode in ("retain", "system"):
        out = subprocess.run([sys.executable, "-c", TRAIN_SCRIPT, str(tmp_path / mode)],
                             capture_output=True,
                             text=True, env=clean_env(COTRAINCTL_MALLOC=mode),
                             check=True).stdout.split()
        runs[out[0]] = out[1:]
    assert set(runs) == {"retained", "system"}
    assert runs["retained"] == runs["system"]  # bit for bit: the same kernels, the same values
    assert len(set(runs["retained"])) == 3  # the weights moved


def test_every_executed_task_gives_the_heap_back_however_it_ends(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from cotrainctl.tasks import execute

    releases: list[int] = []
    monkeypatch.setattr(execute, "release_freed_memory", lambda: releases.append(1) or True)
    with pytest.raises(UsageError, match="unknown task kind"):
        execute.run_inline("no-such-kind", {}, tmp_path)  # fails inside the execution
    assert releases == [1]
