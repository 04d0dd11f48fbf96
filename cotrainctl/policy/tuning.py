"""Per-layer-shape kernel choices: measured once per machine, guessed, or the defaults.

Two choices are equivalent in their numbers (float rounding apart) but not in their speed,
and which one is faster depends on the layer's shape, the thread count and the machine:

* the memory format of a vision stage (:class:`MemoryFormatted`): NCHW (``contiguous``) or
  NHWC (``channels_last``). On oneDNN CPUs NHWC wins for narrow layers and loses for wide
  layers on small images;
* the kernel of a 1-D convolution (:class:`TunedConv1d`): PyTorch's ``native`` convolution or
  ``gemm``, one im2col matrix product, which is faster for some shapes (the 1×1 projections
  onto a few channels; on some machines the wide, short convolutions at the bottom of the
  temporal U-Net).

:func:`tune` runs a module once on sample inputs to record the input shape of each tunable
layer, then picks an option per distinct (layer, input shape). What it does for a shape that
neither cache knows depends on :func:`tuning_mode` (``$COTRAINCTL_TUNING``):

* ``measure`` (the default): shapes with at least :data:`MIN_TIMED_WORK` multiply-adds are
  timed, largest first, forward and backward in one run, by :func:`race`: one warm-up run per
  option, then up to :data:`ROUNDS` alternating runs, an option out of the race as soon as its
  best time is :data:`DROP` over the leader's; an alternative must beat the layer's default by
  :data:`MARGIN`, so that noise does not flip choices. Timing stops once it has taken
  :data:`BUDGET_S` seconds of one call; smaller shapes and those past the budget get the
  layer's :meth:`~Tunable.guess`;
* ``defaults``: no timing at all: each shape gets its layer's :meth:`~Tunable.guess` (a fixed
  rule by shape), unless the disk cache already holds a measured choice
  (``cotrainctl tune`` writes them);
* ``off``: every layer keeps its default (NHWC, PyTorch's conv1d); the caches are not read.

Choices are cached per process by layer signature, shape, thread count and device, so every
model with the same layers in one process gets the same choices, and measured ones on disk
(:data:`CACHE_ENV`, default ``~/.cache/cotrainctl/tuning.json``, keyed also by the torch
version and the CPU model), so a rerun on the same machine computes with the same kernels as
the first run — and so gives the same numbers — instead of re-measuring under whatever load it
meets. :func:`choices` and :func:`apply` read and restore them (the trainer stores them with
its resumable state and in every checkpoint, and a loaded policy applies the ones recorded,
never the caches').
"""

from __future__ import annotations

import copy
import json
import math
import os
import platform
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import torch
from torch import nn
from torch.nn import functional as F

from cotrainctl.fsutil import atomic_write_text
from cotrainctl.policy.tuning_mode import MODE_ENV, MODES, tuning_mode  # noqa: F401 (public here)

#: an alternative must be this much faster than the default to be chosen
MARGIN = 0.05
#: timed rounds at most (after one warm-up run per option), each running every option still in
#: the race once
ROUNDS = 3
#: after a round, an option whose best time is this much over the leader's leaves the race
DROP = 0.25
#: shapes with fewer multiply-adds per forward call are not timed (their layer's guess): the
#: options differ by microseconds there, and a timed run costs a scheduler slice on a loaded
#: machine whatever its size
MIN_TIMED_WORK = 20_000_000
#: seconds of timing one :func:`tune` call may spend in ``measure`` mode before the remaining
#: shapes get their guess (None: no limit, as ``cotrainctl tune`` measures)
BUDGET_S: float | None = 3.0
#: at most this many images per tuning batch of a vision stage. Smaller batches mislead: at
#: 56² crops, width 64, 32 images favour NHWC for the first stages and 128 favour NCHW
MAX_TUNING_IMAGES = 256

_CACHE: dict[tuple[Any, ...], str] = {}
#: environment variable naming the on-disk cache of choices (empty: no disk cache)
CACHE_ENV = "COTRAINCTL_TUNING_CACHE"
_DISK: dict[str, str] | None = None


def now() -> float:
    """The clock the tuning times its runs with (seconds)."""
    return time.perf_counter()


def cache_path() -> Path | None:
    """The on-disk cache of tuning choices, or None when ``$COTRAINCTL_TUNING_CACHE`` is empty."""
    value = os.environ.get(CACHE_ENV)
    if value is None:
        return Path.home() / ".cache" / "cotrainctl" / "tuning.json"
    return Path(value) if value else None


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), else what platform knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _disk_key(key: tuple[Any, ...]) -> str:
    return json.dumps([repr(key), torch.__version__, cpu_model()])


def reset_caches() -> None:
    """Forget every choice held in this process and the disk cache as read, as a new process
    starts: the next :func:`tune` reads :func:`cache_path` again."""
    global _DISK
    _CACHE.clear()
    _DISK = None


def _disk() -> dict[str, str]:
    global _DISK
    if _DISK is None:
        path = cache_path()
        try:
            loaded = json.loads(path.read_text()) if path is not None else {}
            _DISK = {str(k): str(v) for k, v in loaded.items()} if isinstance(loaded, dict) else {}
        except (OSError, ValueError):
            _DISK = {}  # absent or unreadable: measure again and rewrite it
    return _DISK


def _save(new: dict[str, str]) -> None:
    """Merge ``new`` into the on-disk cache (best effort: a read-only home just skips it)."""
    path = cache_path()
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            current = json.loads(path.read_text())
            current = current if isinstance(current, dict) else {}
        except (OSError, ValueError):
            current = {}
        # choices already on disk win: another process may have measured the same shape
        merged = {**new, **current}
        atomic_write_text(path, json.dumps(merged, indent=1, sort_keys=True))
        _disk().update(merged)
    except OSError:
        pass

MEMORY_FORMATS: dict[str, torch.memory_format] = {"contiguous": torch.contiguous_format,
                                                  "channels_last": torch.channels_last}


@runtime_checkable
class Tunable(Protocol):
    """A layer with equivalent implementations to choose from."""

    options: tuple[str, ...]
    choice: str

    def set_choice(self, choice: str) -> None: ...

    def signature(self) -> tuple[Any, ...]: ...

    def work(self, shape: tuple[int, ...]) -> float:
        """Multiply-adds of one forward call on an input of ``shape`` (an estimate)."""
        ...

    def guess(self, shape: tuple[int, ...]) -> str:
        """The option to use for ``shape`` without timing it."""
        ...


class MemoryFormatted(nn.Sequential):
    """An ``nn.Sequential`` that runs in one memory format (same parameters and state keys).

    Its input is converted to the chosen format (a no-op when it already is in it) and its 4-D
    weights are stored in it, so that oneDNN picks its kernels for that layout.
    """

    options: tuple[str, ...] = ("channels_last", "contiguous")

    def __init__(self, *modules: nn.Module, choice: str = "channels_last") -> None:
        super().__init__(*modules)
        self.choice = choice
        self.set_choice(choice)

    def set_choice(self, choice: str) -> None:
        if choice not in MEMORY_FORMATS:
            raise ValueError(f"memory format must be one of {', '.join(MEMORY_FORMATS)}; "
                             f"got {choice!r}")
        self.choice = choice
        fmt = MEMORY_FORMATS[choice]
        for param in self.parameters():
            if param.ndim == 4:
                param.data = param.data.contiguous(memory_format=fmt)

    def signature(self) -> tuple[Any, ...]:
        return ("stage", *(tuple(p.shape) for p in self.parameters()))

    def work(self, shape: tuple[int, ...]) -> float:
        """Each 4-D weight applied at every input pixel (an upper bound: strides ignored)."""
        pixels = math.prod(shape[:1] + shape[2:])
        return float(sum(p.numel() for p in self.parameters() if p.ndim == 4) * pixels)

    def guess(self, shape: tuple[int, ...]) -> str:
        """NHWC: it won every stage of the tiny ResNet18 at 42² crops (AMD EPYC, one thread)."""
        return self.options[0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.contiguous(memory_format=MEMORY_FORMATS[self.choice]))


def conv1d_matrix(weight: torch.Tensor) -> torch.Tensor:
    """A conv1d weight ``(out, in, k)`` as the ``(in·k, out)`` matrix of an im2col product (a
    transposed view; ``.contiguous()`` it to keep one prepared for many calls)."""
    return weight.reshape(weight.shape[0], -1).t()


def matrix_conv1d(x: torch.Tensor, matrix: torch.Tensor, bias: torch.Tensor | None, size: int,
                  stride: int, padding: int) -> torch.Tensor:
    """``F.conv1d`` (dilation 1, one group) of ``x`` ``(B, C, T)`` as one im2col matrix
    product with :func:`conv1d_matrix`'s matrix; the result ``(B, out, T')`` is a time-major
    view."""
    if padding:
        x = F.pad(x, (padding, padding))
    columns = x.unfold(2, size, stride)  # (B, C, T', k)
    batch, channels, steps, _ = columns.shape
    columns = columns.permute(0, 2, 1, 3).reshape(batch * steps, channels * size)
    out = torch.addmm(bias, columns, matrix) if bias is not None else columns @ matrix
    return out.view(batch, steps, -1).transpose(1, 2)


def gemm_conv1d(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, stride: int,
                padding: int) -> torch.Tensor:
    """``F.conv1d`` (dilation 1, one group) as one im2col matrix product."""
    return matrix_conv1d(x, conv1d_matrix(weight), bias, weight.shape[-1], stride,
                         padding).contiguous()


#: :meth:`TunedConv1d.guess` picks ``gemm`` for 1×1 convolutions with at most this many outputs
GEMM_GUESS_MAX_OUT = 4


class TunedConv1d(nn.Conv1d):
    """``nn.Conv1d`` (same parameters and state keys) with a ``native`` or ``gemm`` kernel."""

    options: tuple[str, ...] = ("native", "gemm")

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.choice = "native"
        if self.groups != 1 or self.dilation != (1,) or not isinstance(self.padding, tuple) \
                or self.padding_mode != "zeros":
            self.options = ("native",)

    def set_choice(self, choice: str) -> None:
        if choice not in self.options:
            raise ValueError(f"conv1d kernel must be one of {', '.join(self.options)}; "
                             f"got {choice!r}")
        self.choice = choice

    def signature(self) -> tuple[Any, ...]:
        return ("conv1d", self.in_channels, self.out_channels, self.kernel_size, self.stride,
                self.padding)

    def work(self, shape: tuple[int, ...]) -> float:
        size, stride = self.kernel_size[0], self.stride[0]
        padding = int(self.padding[0]) if isinstance(self.padding, tuple) else 0
        steps = max(1, (shape[-1] + 2 * padding - size) // stride + 1)
        return float(shape[0] * steps * self.out_channels * self.in_channels * size)

    def guess(self, shape: tuple[int, ...]) -> str:
        """``gemm`` for a 1×1 projection onto at most :data:`GEMM_GUESS_MAX_OUT` channels (the
        U-Net's last layer: 0.6–0.95× PyTorch's time at batch 64, AMD EPYC, one thread),
        PyTorch's kernel elsewhere (1.1–3.6× faster there on the same machine)."""
        if "gemm" in self.options and self.kernel_size == (1,) \
                and self.out_channels <= GEMM_GUESS_MAX_OUT:
            return "gemm"
        return "native"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.choice == "gemm":
            return gemm_conv1d(x, self.weight, self.bias, self.stride[0], int(self.padding[0]))
        return super().forward(x)


def tunables(root: nn.Module) -> Iterator[tuple[str, Tunable]]:
    """The tunable layers of ``root`` with their qualified names (outermost first)."""
    for name, module in root.named_modules():
        if isinstance(module, Tunable) and len(module.options) > 1:
            yield name, module


def choices(root: nn.Module) -> dict[str, str]:
    """The current choice of every tunable layer, by qualified name."""
    return {name: module.choice for name, module in tunables(root)}


def apply(root: nn.Module, chosen: dict[str, str]) -> None:
    """Restore :func:`choices` (names that ``root`` lacks are an error)."""
    layers = dict(tunables(root))
    unknown = sorted(set(chosen) - set(layers))
    if unknown:
        raise ValueError(f"tuning names layer(s) the model lacks: {', '.join(unknown)}")
    for name, choice in chosen.items():
        layers[name].set_choice(choice)


def race(options: tuple[str, ...], run: Callable[[], None], select: Callable[[str], None],
         *, rounds: int = ROUNDS, drop: float = DROP, deadline: float = math.inf
         ) -> dict[str, float]:
    """The best time of each option: ``run()`` once per option (``select(option)`` before, not
    timed) as a warm-up, then rounds that time every option still in the race once, alternating.

    After each round, an option whose best time is over ``(1 + drop)`` × the leader's leaves
    the race (its best so far is returned); the race ends with one option left, after
    ``rounds`` rounds, or after the first round that ends past ``deadline`` (a :func:`now`
    time). An option never timed (``rounds`` 0) has an infinite time.
    """
    for option in options:  # allocations and kernel selection
        select(option)
        run()
    best = {option: math.inf for option in options}
    racing = list(options)
    for _ in range(rounds):
        for option in racing:
            select(option)
            start = now()
            run()
            best[option] = min(best[option], now() - start)
        leader = min(best[option] for option in racing)
        racing = [option for option in racing if best[option] <= (1.0 + drop) * leader]
        if len(racing) == 1 or now() >= deadline:
            break
    return best


def pick(times: dict[str, float], default: str) -> str:
    """The fastest option when it beats ``default`` by :data:`MARGIN`, else ``default``."""
    fastest = min(times, key=times.__getitem__)
    return fastest if times[fastest] < (1.0 - MARGIN) * times[default] else default


def _time_options(layer: Tunable, shape: tuple[int, ...], device: torch.device,
                  backward: bool, *, rounds: int, drop: float, deadline: float
                  ) -> dict[str, float]:
    """:func:`race` of the options of ``layer`` on a random input of ``shape``."""
    probe = copy.deepcopy(layer)
    assert isinstance(probe, nn.Module)
    probe.train(backward)
    generator = torch.Generator(device="cpu").manual_seed(0)
    x = torch.randn(shape, generator=generator).to(device)
    x.requires_grad_(backward)

    def run() -> None:
        if backward:  # forward and backward in one timed run: what a training step costs
            probe.zero_grad(set_to_none=True)
            probe(x).sum().backward()
        else:
            with torch.no_grad():
                probe(x)
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    return race(layer.options, run, probe.set_choice, rounds=rounds, drop=drop,
                deadline=deadline)


def _input_shapes(layers: dict[str, Tunable], sample: Callable[[], Any], batch_scale: int
                  ) -> dict[str, tuple[int, ...]]:
    """The first input shape of each layer while ``sample`` runs, its first dimension
    multiplied by ``batch_scale``."""
    shapes: dict[str, tuple[int, ...]] = {}
    hooks = []
    for name, layer in layers.items():
        assert isinstance(layer, nn.Module)

        def record(_module: nn.Module, args: tuple[Any, ...], name: str = name) -> None:
            shape = tuple(args[0].shape)
            shapes.setdefault(name, (shape[0] * batch_scale, *shape[1:]))

        hooks.append(layer.register_forward_pre_hook(record))
    try:
        with torch.no_grad(), torch.random.fork_rng(devices=[]):
            sample()
    finally:
        for hook in hooks:
            hook.remove()
    return shapes


def tune(root: nn.Module, sample: Callable[[], Any], *, device: torch.device,
         backward: bool = True, max_images: int = MAX_TUNING_IMAGES, batch_scale: int = 1,
         mode: str | None = None,
         rounds: int = ROUNDS, drop: float = DROP, min_work: float = MIN_TIMED_WORK,
         budget_s: float | None = BUDGET_S,
         progress: Callable[[int, int], None] | None = None) -> dict[str, str]:
    """Set an option for every tunable layer of ``root`` (see the module docstring); returns
    the choices by layer name.

    Args:
        root: the model (its tunable layers are changed in place; nothing else is).
        sample: runs ``root`` once on representative inputs (under ``no_grad``; the global RNG
            is restored afterwards), to record the input shape of each layer.
        device: where the layers run.
        backward: time forward + backward (training) rather than forward only (inference).
        max_images: the batch of 4-D (image) inputs is cut to this many for the timing.
        batch_scale: ``sample`` runs a batch this many times smaller than the one to tune for
            (every tunable layer's first dimension is proportional to the batch): the shapes
            it records are scaled up, so recording them costs a fraction of a forward pass.
        mode: ``measure``, ``defaults`` or ``off`` (None: :func:`tuning_mode`).
        rounds, drop: of :func:`race`.
        min_work: shapes with fewer multiply-adds per forward call get their guess untimed.
        budget_s: seconds of timing after which the remaining shapes get their guess (None:
            no limit).
        progress: called with (shapes done, shapes) after each distinct shape.
    """
    mode = tuning_mode() if mode is None else mode
    if mode not in MODES:
        raise ValueError(f"tuning mode must be one of {', '.join(MODES)}; got {mode!r}")
    layers = dict(tunables(root))
    if mode == "off":
        for layer in layers.values():
            layer.set_choice(layer.options[0])
        return choices(root)
    shapes = _input_shapes(layers, sample, batch_scale)
    threads = torch.get_num_threads()
    keyed: dict[tuple[Any, ...], tuple[Tunable, tuple[int, ...], list[str]]] = {}
    for name, shape in shapes.items():
        layer = layers[name]
        if len(shape) == 4:
            shape = (min(shape[0], max_images), *shape[1:])
        key = (layer.signature(), shape, threads, str(device), backward)
        keyed.setdefault(key, (layer, shape, []))[2].append(name)
    deadline = math.inf if budget_s is None or mode != "measure" else now() + budget_s
    measured: dict[str, str] = {}
    # the costliest shapes first: a budget spent goes where the choice matters most
    order = sorted(keyed, key=lambda k: -keyed[k][0].work(keyed[k][1]))
    for done, key in enumerate(order, start=1):
        layer, shape, names = keyed[key]
        known = _disk().get(_disk_key(key))
        if key not in _CACHE and known in layer.options:
            _CACHE[key] = known
        if key not in _CACHE:
            if mode == "measure" and layer.work(shape) >= min_work and now() < deadline:
                times = _time_options(layer, shape, device, backward, rounds=rounds,
                                      drop=drop, deadline=deadline)
                _CACHE[key] = pick(times, layer.options[0])
                measured[_disk_key(key)] = _CACHE[key]
            else:
                _CACHE[key] = layer.guess(shape)
        for name in names:
            layers[name].set_choice(_CACHE[key])
        if progress is not None:
            progress(done, len(order))
    if measured:
        _save(measured)
    return choices(root)
