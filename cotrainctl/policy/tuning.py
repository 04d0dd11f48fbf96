"""Per-layer-shape kernel choices, measured once per process at start-up.

Two choices are equivalent in their numbers (float rounding apart) but not in their speed,
and which one is faster depends on the layer's shape, the thread count and the machine:

* the memory format of a vision stage (:class:`MemoryFormatted`): NCHW (``contiguous``) or
  NHWC (``channels_last``). On oneDNN CPUs NHWC wins for narrow layers and loses for wide
  layers on small images;
* the kernel of a 1-D convolution (:class:`TunedConv1d`): PyTorch's ``native`` convolution or
  ``gemm``, one im2col matrix product, which is faster for the wide, short convolutions at the
  bottom of the temporal U-Net (1024 channels over 4 time steps).

:func:`tune` runs a module once on sample inputs to record the input shape of each tunable
layer, then times every option of every distinct (layer, input shape) on random inputs of that
shape, forward and backward alternately, and keeps the fastest (an alternative must beat the
layer's default by :data:`MARGIN`, so that noise does not flip choices). Results are cached per
process by layer signature, shape, thread count and device, so every model with the same layers
in one process gets the same choices, and on disk (:data:`CACHE_ENV`, default
``~/.cache/cotrainctl/tuning.json``, keyed also by the torch version and the CPU model), so a
rerun on the same machine computes with the same kernels as the first run — and so gives the
same numbers — instead of re-measuring under whatever load it meets. :func:`choices` and
:func:`apply` read and restore them (the trainer stores them with its resumable state, so that
a resumed run computes with the kernels it started with, on any machine).
"""

from __future__ import annotations

import copy
import json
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

#: an alternative must be this much faster than the default to be chosen
MARGIN = 0.05
#: timed runs per option (after one warm-up run), alternating between the options
REPEATS = 3
#: at most this many images per tuning batch of a vision stage. Smaller batches mislead: at
#: 56² crops, width 64, 32 images favour NHWC for the first stages and 128 favour NCHW
MAX_TUNING_IMAGES = 256

_CACHE: dict[tuple[Any, ...], str] = {}
#: environment variable naming the on-disk cache of choices (empty: no disk cache)
CACHE_ENV = "COTRAINCTL_TUNING_CACHE"
_DISK: dict[str, str] | None = None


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


def _time_options(layer: Tunable, shape: tuple[int, ...], device: torch.device,
                  backward: bool) -> dict[str, float]:
    """Best time of each option of ``layer`` on a random input of ``shape``."""
    probe = copy.deepcopy(layer)
    assert isinstance(probe, nn.Module)
    probe.train(backward)
    generator = torch.Generator(device="cpu").manual_seed(0)
    x = torch.randn(shape, generator=generator).to(device)
    x.requires_grad_(backward)

    def run() -> None:
        if backward:
            probe.zero_grad(set_to_none=True)
            probe(x).sum().backward()
        else:
            with torch.no_grad():
                probe(x)
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    best = {option: float("inf") for option in layer.options}
    for option in layer.options:  # warm-up: allocations and kernel selection
        probe.set_choice(option)
        run()
    for _ in range(REPEATS):
        for option in layer.options:
            probe.set_choice(option)
            start = time.perf_counter()
            run()
            best[option] = min(best[option], time.perf_counter() - start)
    return best


def _input_shapes(layers: dict[str, Tunable], sample: Callable[[], Any]
                  ) -> dict[str, tuple[int, ...]]:
    """The first input shape of each layer while ``sample`` runs."""
    shapes: dict[str, tuple[int, ...]] = {}
    hooks = []
    for name, layer in layers.items():
        assert isinstance(layer, nn.Module)

        def record(_module: nn.Module, args: tuple[Any, ...], name: str = name) -> None:
            shapes.setdefault(name, tuple(args[0].shape))

        hooks.append(layer.register_forward_pre_hook(record))
    try:
        with torch.no_grad(), torch.random.fork_rng(devices=[]):
            sample()
    finally:
        for hook in hooks:
            hook.remove()
    return shapes


def tune(root: nn.Module, sample: Callable[[], Any], *, device: torch.device,
         backward: bool = True, max_images: int = MAX_TUNING_IMAGES) -> dict[str, str]:
    """Measure and set the fastest option of every tunable layer of ``root``; returns them.

    Args:
        root: the model (its tunable layers are changed in place; nothing else is).
        sample: runs ``root`` once on representative inputs (under ``no_grad``; the global RNG
            is restored afterwards), to record the input shape of each layer.
        device: where the layers run.
        backward: time forward + backward (training) rather than forward only (inference).
        max_images: the batch of 4-D (image) inputs is cut to this many for the timing.
    """
    layers = dict(tunables(root))
    shapes = _input_shapes(layers, sample)
    threads = torch.get_num_threads()
    measured: dict[str, str] = {}
    for name, shape in shapes.items():
        layer = layers[name]
        if len(shape) == 4:
            shape = (min(shape[0], max_images), *shape[1:])
        key = (layer.signature(), shape, threads, str(device), backward)
        known = _disk().get(_disk_key(key))
        if key not in _CACHE and known in layer.options:
            _CACHE[key] = known
        if key not in _CACHE:
            times = _time_options(layer, shape, device, backward)
            default = layer.options[0]
            fastest = min(times, key=times.__getitem__)
            _CACHE[key] = (fastest if times[fastest] < (1.0 - MARGIN) * times[default]
                           else default)
            measured[_disk_key(key)] = _CACHE[key]
        layer.set_choice(_CACHE[key])
    if measured:
        _save(measured)
    return choices(root)
