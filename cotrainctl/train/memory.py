"""Keep the memory one training step frees for the next one (glibc's allocator).

A pixel policy's training step makes and drops the same large activations every step: the
ResNet stem's output of a batch-64 step on two 84² cameras is 58 MB per camera, and so are the
normalized copy and the gradients of the max-pool, the ReLU and the GroupNorm behind it. With
glibc's defaults a block above the mmap threshold (at most 32 MB while glibc adjusts it by
itself) gets a fresh ``mmap`` and is unmapped on free, and the heap's top is trimmed once more
than twice the threshold is free, so the kernel zeroes and faults in such blocks again and
again (``ru_minflt`` counts them).

:func:`retain_freed_memory` raises both thresholds to :data:`RETAIN_BYTES` for the process
(``mallopt``: ``M_MMAP_THRESHOLD`` and ``M_TRIM_THRESHOLD``): blocks up to 1 GiB come from the
heap, whose free memory stays for the next step, and larger ones (a dataset, a checkpoint) are
still mapped and returned on free. glibc 2.34 and older refuse an mmap threshold above 32 MiB;
there no block is mapped on its own instead (``M_MMAP_MAX`` = 0), so every block comes from the
heap. glibc keeps a thread's blocks in a heap of its own of at most 64 MB, so this helps the
main thread (where the step and its autograd run) and smaller blocks of other threads. The
numbers do not change: the same kernels run on the same values. The trainer applies it to CPU
trainings only (a GPU's activations are not in the C library's heap).

The heap keeps its peak while the process lives: :func:`release_freed_memory`
(``malloc_trim``) gives its free pages back, which :meth:`Trainer.run` does when it ends
(returning or raising), and the task execution after every task, however it ends (a pooled
worker's, a Slurm job's, :func:`~cotrainctl.tasks.execute.run_inline`'s).
``$COTRAINCTL_MALLOC`` = ``system`` keeps glibc's defaults. On a C library other than glibc
(macOS, musl), or with another allocator loaded in glibc's place
(jemalloc, tcmalloc, mimalloc: these ignore the calls), nothing is changed and the state is
``"unavailable"``.
"""

from __future__ import annotations

import ctypes
import functools
import os
import platform
from pathlib import Path

from cotrainctl.errors import env_choice

MODE_ENV = "COTRAINCTL_MALLOC"
#: the values of :data:`MODE_ENV` (the first is the default)
MODES: tuple[str, ...] = ("retain", "system")
#: blocks up to this size come from the heap, and this much free memory stays at its top
RETAIN_BYTES = 1 << 30
#: ``mallopt`` parameter numbers (glibc's ``malloc.h``)
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
M_MMAP_MAX = -4
#: allocators that take malloc's place when loaded (``LD_PRELOAD``) and ignore ``mallopt``
OTHER_ALLOCATORS = ("jemalloc", "tcmalloc", "mimalloc", "hoard")

#: what :func:`retain_freed_memory` did in this process: None until it has acted
_applied: str | None = None


def malloc_mode() -> str:
    """``$COTRAINCTL_MALLOC``: ``retain`` (unset or empty) or ``system``."""
    return env_choice(MODE_ENV, MODES)


def _other_allocator(maps: Path = Path("/proc/self/maps")) -> str | None:
    """The name of an allocator loaded in glibc's place (``LD_PRELOAD``, or mapped into this
    process), or None."""
    names = os.environ.get("LD_PRELOAD", "")
    try:
        names += maps.read_text(errors="replace")
    except OSError:
        pass
    return next((name for name in OTHER_ALLOCATORS if f"lib{name}" in names), None)


@functools.cache
def _glibc() -> ctypes.CDLL | None:
    """glibc's own library, looked up once per process; None off glibc or where another
    allocator takes malloc's place."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    if _other_allocator() is not None:
        return None
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return None
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    libc.mallopt.restype = ctypes.c_int
    libc.malloc_trim.argtypes = [ctypes.c_size_t]
    libc.malloc_trim.restype = ctypes.c_int
    return libc


def allocator_state() -> str:
    """``"retained"`` once :func:`retain_freed_memory` has acted in this process, ``"system"``
    otherwise (or ``"unavailable"`` where it could not)."""
    return _applied or "system"


def retain_freed_memory(*, force: bool = False) -> str:
    """Make glibc keep freed memory for reuse (at most once per process); say what holds.

    Returns ``"retained"`` (now or earlier in this process: it is not undone), ``"system"``
    (``$COTRAINCTL_MALLOC`` asked for glibc's defaults; ``force`` ignores it) or
    ``"unavailable"`` (not glibc, or ``mallopt`` refused).
    """
    global _applied
    if _applied is not None:
        return _applied
    if not force and malloc_mode() == "system":
        return "system"
    libc = _glibc()
    ok = libc is not None and _keep_freed_blocks(libc) \
        and libc.mallopt(M_TRIM_THRESHOLD, RETAIN_BYTES) == 1
    _applied = "retained" if ok else "unavailable"
    return _applied


def _keep_freed_blocks(libc: ctypes.CDLL) -> bool:
    """Blocks up to :data:`RETAIN_BYTES` from the heap; where glibc refuses that threshold
    (2.34 and older: at most 32 MiB), no block mapped on its own."""
    return libc.mallopt(M_MMAP_THRESHOLD, RETAIN_BYTES) == 1 or libc.mallopt(M_MMAP_MAX, 0) == 1


def release_freed_memory() -> bool:
    """Give the free memory of glibc's heaps back to the kernel (``malloc_trim(0)``); True if
    any was given back. Nothing happens unless :func:`retain_freed_memory` retained it."""
    libc = _glibc() if _applied == "retained" else None
    return bool(libc is not None and libc.malloc_trim(0))
