"""Checkpoints on disk: safetensors weights and JSON config/state, written atomically.

A checkpoint is a folder::

    config.json          policy class, policy config + normalizer (enough to rebuild it)
    policy.safetensors   EMA weights (the weights that are evaluated)
    checkpoint.json      step, code version, data ids, offline metrics, kernel choices
    model.safetensors    raw (non-EMA) weights            ┐ resumable checkpoints only
    state.safetensors    optimizer / strategy / RNG tensors │
    state.json           scheduler, sampler, EMA step, …   ┘

A folder is written under a temporary name and renamed into place, so a reader never sees a
half-written checkpoint. Nothing is unpickled when loading.

``config.json`` names the policy class (``"class"``, a name of
:mod:`cotrainctl.policy.registry`) unless it is ``diffusion``, so that diffusion checkpoints
keep the format they always had; loading builds the class the file names.

``checkpoint.json`` → ``policy_tuning`` holds the memory format / kernel of every tunable layer
(:mod:`cotrainctl.policy.tuning`) the saved weights computed with in the trainer; loading
applies them, whatever this machine's tuning cache says, so that a loaded policy computes the
trainer's numbers. A checkpoint without it (written before it was recorded) computed with the
layers' defaults, which loading then keeps.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from cotrainctl.data.normalizer import Normalizer
from cotrainctl.errors import CotrainError, UsageError
from cotrainctl.policy import tuning
from cotrainctl.policy.base import Policy, PolicyConfigLike
from cotrainctl.policy.registry import (
    DEFAULT_POLICY_CLASS,
    build_policy,
    class_name_of,
    config_from_dict,
)

CONFIG_FILE = "config.json"
POLICY_WEIGHTS = "policy.safetensors"
INFO_FILE = "checkpoint.json"
MODEL_WEIGHTS = "model.safetensors"
STATE_TENSORS = "state.safetensors"
STATE_FILE = "state.json"
LATEST_POINTER = "LATEST"
#: the key of ``checkpoint.json`` holding the saved weights' kernel choices (layer → choice)
POLICY_TUNING = "policy_tuning"
#: files a published (evaluation-only) checkpoint keeps
PUBLISHED_FILES: tuple[str, ...] = (CONFIG_FILE, POLICY_WEIGHTS, INFO_FILE)

#: bytes per element of the safetensors dtypes a checkpoint may hold
SAFETENSORS_ITEMSIZE: dict[str, int] = {
    "BOOL": 1, "U8": 1, "I8": 1, "F8_E5M2": 1, "F8_E4M3": 1, "I16": 2, "U16": 2, "F16": 2,
    "BF16": 2, "I32": 4, "U32": 4, "F32": 4, "I64": 8, "U64": 8, "F64": 8}
#: the largest safetensors header accepted (the safetensors library's own limit)
MAX_SAFETENSORS_HEADER = 100_000_000


class CheckpointError(UsageError):
    """A checkpoint file that is missing, truncated or corrupt; the message names the file.

    A :class:`~cotrainctl.errors.UsageError`: the CLI exits with code 2.
    """


class CheckpointMissingError(CheckpointError, FileNotFoundError):
    """A checkpoint folder or file that does not exist (also a :class:`FileNotFoundError`)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


@dataclass
class CheckpointContents:
    """Everything one checkpoint folder holds, in memory."""

    config: PolicyConfigLike
    normalizer: Normalizer
    ema_weights: dict[str, torch.Tensor]
    info: dict[str, Any]
    model_weights: dict[str, torch.Tensor] | None = None
    state_tensors: dict[str, torch.Tensor] | None = None
    state: dict[str, Any] | None = None


def _cpu(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().contiguous() for k, v in tensors.items()}


def write_checkpoint(folder: Path, contents: CheckpointContents) -> Path:
    """Write a checkpoint folder atomically (replacing an older one of the same name)."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = folder.with_name(f".{folder.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    config: dict[str, Any] = {"policy": contents.config.to_dict(),
                              "normalizer": contents.normalizer.to_dict()}
    name = class_name_of(contents.config)
    if name != DEFAULT_POLICY_CLASS:
        config = {"class": name, **config}
    (tmp / CONFIG_FILE).write_text(json.dumps(config, indent=1))
    save_file(_cpu(contents.ema_weights), str(tmp / POLICY_WEIGHTS))
    (tmp / INFO_FILE).write_text(json.dumps(contents.info, indent=1))
    if contents.model_weights is not None:
        save_file(_cpu(contents.model_weights), str(tmp / MODEL_WEIGHTS))
        save_file(_cpu(contents.state_tensors or {}), str(tmp / STATE_TENSORS))
        (tmp / STATE_FILE).write_text(json.dumps(contents.state or {}))
    _fsync_folder(tmp)
    _replace_folder(tmp, folder)
    return folder


def _fsync_folder(folder: Path) -> None:
    for path in folder.iterdir():
        with open(path, "rb") as fh:
            os.fsync(fh.fileno())


def _replace_folder(source: Path, destination: Path) -> None:
    if destination.exists():
        old = destination.with_name(f".{destination.name}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(destination, old)
        os.replace(source, destination)
        shutil.rmtree(old)
    else:
        os.replace(source, destination)


def read_checkpoint(folder: Path, *, with_state: bool = False) -> CheckpointContents:
    """Read a checkpoint folder (the training state too with ``with_state``).

    Every file is checked before it is used (see :func:`read_safetensors`, :func:`read_json`).

    Raises:
        CheckpointMissingError: when the folder or one of its files is missing (also a
            FileNotFoundError).
        CheckpointError: when a file is truncated or corrupt, naming the file and the problem.
    """
    folder = Path(folder)
    needed = list(PUBLISHED_FILES) + ([MODEL_WEIGHTS, STATE_TENSORS, STATE_FILE]
                                      if with_state else [])
    missing = [name for name in needed if not (folder / name).is_file()]
    if missing:
        raise CheckpointMissingError(f"checkpoint {folder} lacks {', '.join(missing)}")
    config_path = folder / CONFIG_FILE
    policy_config, normalizer = _policy_config_of(config_path, read_json(config_path))
    contents = CheckpointContents(
        config=policy_config, normalizer=normalizer,
        ema_weights=read_safetensors(folder / POLICY_WEIGHTS),
        info=read_json(folder / INFO_FILE))
    if with_state:
        contents.model_weights = read_safetensors(folder / MODEL_WEIGHTS)
        contents.state_tensors = read_safetensors(folder / STATE_TENSORS)
        contents.state = read_json(folder / STATE_FILE)
    return contents


def read_json(path: Path) -> dict[str, Any]:
    """The JSON object in ``path``.

    Raises:
        CheckpointMissingError: when the file does not exist.
        CheckpointError: when it cannot be read, is not UTF-8 JSON or holds no JSON object.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CheckpointMissingError(f"{path}: no such file") from None
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise CheckpointError(f"{path}: not a JSON file (not UTF-8 text: {exc})") from None
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise CheckpointError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: must hold a JSON object, got a JSON "
                              f"{type(data).__name__}")
    return data


def _policy_config_of(path: Path, config: dict[str, Any]) -> tuple[PolicyConfigLike, Normalizer]:
    """The policy config and normalizer a ``config.json`` (read from ``path``) describes."""
    for key in ("policy", "normalizer"):
        if not isinstance(config.get(key), dict):
            raise CheckpointError(f"{path}: needs a '{key}' object (has: "
                                  f"{', '.join(sorted(config)) or 'nothing'})")
    name = config.get("class", DEFAULT_POLICY_CLASS)
    if not isinstance(name, str):
        raise CheckpointError(f"{path}: 'class' must be a policy class name, got {name!r}")
    try:
        policy_config = config_from_dict(config["policy"], name)
        normalizer = Normalizer.from_dict(config["normalizer"])
    except (CotrainError, ValueError, TypeError, KeyError, AttributeError) as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    return policy_config, normalizer


def check_safetensors(path: Path) -> dict[str, dict[str, Any]]:
    """Check a safetensors file's header against the file's size; its tensor entries.

    Reads the 8-byte header length and then the header only, so a file that declares a
    header or tensors larger than itself (truncated or corrupt) is refused without allocating
    anything of the declared size.

    Raises:
        CheckpointMissingError: when the file does not exist.
        CheckpointError: naming the file and the first problem found.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            prefix = fh.read(8)
            if len(prefix) < 8:
                raise CheckpointError(
                    f"{path}: {'is empty' if not prefix else f'has only {len(prefix)} bytes'}; "
                    "a safetensors file starts with an 8-byte header length (truncated or not "
                    "a safetensors file)")
            (length,) = struct.unpack("<Q", prefix)
            if length > size - 8:
                raise CheckpointError(
                    f"{path}: its header length says {length} bytes but only {size - 8} bytes "
                    "follow it (truncated or not a safetensors file)")
            if length > MAX_SAFETENSORS_HEADER:
                raise CheckpointError(f"{path}: its header length says {length} bytes, more "
                                      f"than the {MAX_SAFETENSORS_HEADER} a safetensors header "
                                      "may have (corrupt)")
            raw = fh.read(length)
    except FileNotFoundError:
        raise CheckpointMissingError(f"{path}: no such file") from None
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        header = json.loads(raw.decode("utf-8"))
    except ValueError as exc:  # UnicodeDecodeError is one too
        raise CheckpointError(f"{path}: its safetensors header is not JSON ({exc}); "
                              "corrupt or not a safetensors file") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{path}: its safetensors header must be a JSON object, got a "
                              f"JSON {type(header).__name__} (corrupt)")
    data_bytes = size - 8 - length
    tensors = {name: entry for name, entry in header.items() if name != "__metadata__"}
    for name, entry in tensors.items():
        _check_tensor_entry(path, name, entry, data_bytes)
    return tensors


def _check_tensor_entry(path: Path, name: str, entry: Any, data_bytes: int) -> None:
    """Raise CheckpointError unless one header entry describes a tensor inside the file."""
    where = f"{path}: tensor '{name}'"
    if not isinstance(entry, dict):
        raise CheckpointError(f"{where}: its header entry must be an object, got {entry!r}")
    dtype, shape, offsets = entry.get("dtype"), entry.get("shape"), entry.get("data_offsets")
    if dtype not in SAFETENSORS_ITEMSIZE:
        raise CheckpointError(f"{where}: unknown dtype {dtype!r} (allowed: "
                              f"{', '.join(SAFETENSORS_ITEMSIZE)})")
    if not isinstance(shape, list) or not all(
            isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape):
        raise CheckpointError(f"{where}: its shape must be a list of sizes >= 0, got {shape!r}")
    if not isinstance(offsets, list) or len(offsets) != 2 or not all(
            isinstance(o, int) and not isinstance(o, bool) for o in offsets) \
            or not 0 <= offsets[0] <= offsets[1]:
        raise CheckpointError(f"{where}: its data_offsets must be [start, end] with "
                              f"0 <= start <= end, got {offsets!r}")
    needed = math.prod(shape) * SAFETENSORS_ITEMSIZE[dtype]  # Python ints: no overflow
    if needed > data_bytes:
        raise CheckpointError(f"{where} declares shape {shape} of {dtype} ({needed} bytes), "
                              f"more than the {data_bytes} bytes of tensor data the file holds "
                              "(truncated or corrupt)")
    if offsets[1] > data_bytes:
        raise CheckpointError(f"{where}: its data ends at byte {offsets[1]} but the file holds "
                              f"only {data_bytes} bytes of tensor data (truncated)")
    if offsets[1] - offsets[0] != needed:
        raise CheckpointError(f"{where}: its data_offsets span {offsets[1] - offsets[0]} bytes "
                              f"but shape {shape} of {dtype} needs {needed} (corrupt)")


def read_safetensors(path: Path) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file, once :func:`check_safetensors` has accepted it.

    Raises:
        CheckpointMissingError: when the file does not exist.
        CheckpointError: naming the file and the problem when it is truncated or corrupt.
    """
    path = Path(path)
    check_safetensors(path)
    try:
        return load_file(str(path))
    except Exception as exc:  # safetensors raises its own SafetensorError, OSError, …
        raise CheckpointError(f"{path}: not a readable safetensors file "
                              f"({exc.__class__.__name__}: {exc})") from None


def load_weights(module: Policy, weights: dict[str, torch.Tensor], path: Path) -> None:
    """``module.load_state_dict(weights)``, refusing (CheckpointError naming ``path``) weights
    that lack a tensor the module has, have one it has not, or have one of another shape."""
    expected = module.state_dict()
    for name, tensor in weights.items():
        if name in expected and tuple(tensor.shape) != tuple(expected[name].shape):
            raise CheckpointError(
                f"{path}: tensor '{name}' has shape {list(tensor.shape)} but the "
                f"{type(module).__name__} its config.json describes needs "
                f"{list(expected[name].shape)}")
    missing = [name for name in expected if name not in weights]
    unexpected = [name for name in weights if name not in expected]
    for names, what in ((missing, f"lacks tensor(s) the {type(module).__name__} of its "
                                  "config.json needs"),
                        (unexpected, f"has tensor(s) the {type(module).__name__} of its "
                                     "config.json does not")):
        if names:
            more = f" and {len(names) - 5} more" if len(names) > 5 else ""
            raise CheckpointError(f"{path}: {what}: {', '.join(names[:5])}{more}")
    try:
        module.load_state_dict(weights)
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: weights do not fit the model: {exc}") from None


def load_policy(checkpoint_dir: Path, device: str = "cpu") -> Policy:
    """The EMA policy of a checkpoint folder (of the class it names), in evaluation mode on
    ``device``, its parameters frozen, its layers on the kernels the checkpoint records.

    Frozen as the trainer's EMA model is: PyTorch picks some inference kernels by whether a
    parameter requires grad, even under ``no_grad`` (seen on AMD EPYC: actions 7e-8 apart with
    the same weights), so a loaded policy computes exactly what the EMA model it was saved from
    computes only when both agree on it. A policy for rollouts needs no gradients anyway.
    """
    contents = read_checkpoint(Path(checkpoint_dir))
    policy = build_policy(contents.config, contents.normalizer)
    apply_recorded_tuning(policy, contents.info, Path(checkpoint_dir) / INFO_FILE)
    load_weights(policy, contents.ema_weights, Path(checkpoint_dir) / POLICY_WEIGHTS)
    policy.requires_grad_(False)
    return policy.to(device).eval()


def apply_recorded_tuning(policy: torch.nn.Module, info: dict[str, Any], path: Path) -> None:
    """Set the kernel choices ``info`` (a ``checkpoint.json`` read from ``path``) records under
    :data:`POLICY_TUNING`; none recorded: the layers' defaults stay."""
    recorded = info.get(POLICY_TUNING)
    if recorded is None:
        return
    if not isinstance(recorded, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in recorded.items()):
        raise CheckpointError(f"{path}: '{POLICY_TUNING}' must map layer names to choices, "
                              f"got {recorded!r}")
    try:
        tuning.apply(policy, recorded)
    except ValueError as exc:
        raise CheckpointError(f"{path}: '{POLICY_TUNING}': {exc}") from None


def publish_checkpoint(source: Path, destination: Path) -> Path:
    """Copy the evaluation files of a checkpoint (no training state) to ``destination``."""
    destination = Path(destination)
    tmp = destination.with_name(f".{destination.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for name in PUBLISHED_FILES:
        shutil.copy2(Path(source) / name, tmp / name)
    _replace_folder(tmp, destination)
    return destination


def strip_training_state(folder: Path) -> None:
    """Delete the resumable-state files of a checkpoint, keeping the published ones."""
    for name in (MODEL_WEIGHTS, STATE_TENSORS, STATE_FILE):
        (Path(folder) / name).unlink(missing_ok=True)


def write_latest_pointer(root: Path, name: str) -> None:
    """Atomically point ``root/LATEST`` at the checkpoint folder ``name``."""
    tmp = root / f".{LATEST_POINTER}.tmp"
    tmp.write_text(name)
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, root / LATEST_POINTER)


def latest_checkpoint(root: Path) -> Path | None:
    """The folder ``root/LATEST`` points at, or None when there is none yet."""
    pointer = Path(root) / LATEST_POINTER
    if not pointer.exists():
        return None
    folder = Path(root) / pointer.read_text().strip()
    return folder if folder.exists() else None
