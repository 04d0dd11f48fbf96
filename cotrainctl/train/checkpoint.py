"""Checkpoints on disk: safetensors weights and JSON config/state, written atomically.

A checkpoint is a folder::

    config.json          policy class, policy config + normalizer (enough to rebuild it)
    policy.safetensors   EMA weights (the weights that are evaluated)
    checkpoint.json      step, code version, data ids, offline metrics
    model.safetensors    raw (non-EMA) weights            ┐ resumable checkpoints only
    state.safetensors    optimizer / strategy / RNG tensors │
    state.json           scheduler, sampler, EMA step, …   ┘

A folder is written under a temporary name and renamed into place, so a reader never sees a
half-written checkpoint. Nothing is unpickled when loading.

``config.json`` names the policy class (``"class"``, a name of
:mod:`cotrainctl.policy.registry`) unless it is ``diffusion``, so that diffusion checkpoints
keep the format they always had; loading builds the class the file names.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

import cotrainctl
from cotrainctl.data.normalizer import Normalizer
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
#: files a published (evaluation-only) checkpoint keeps
PUBLISHED_FILES: tuple[str, ...] = (CONFIG_FILE, POLICY_WEIGHTS, INFO_FILE)


def code_version() -> str:
    """Package version plus the git commit of the source tree when there is one."""
    try:
        version = metadata.version("cotrainctl")
    except metadata.PackageNotFoundError:
        version = getattr(cotrainctl, "__version__", "unknown")
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"],
                                cwd=Path(__file__).resolve().parent, capture_output=True,
                                text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return version
    return f"{version}+g{commit}" if commit else version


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

    Raises:
        FileNotFoundError: when the folder or one of its files is missing.
    """
    folder = Path(folder)
    needed = list(PUBLISHED_FILES) + ([MODEL_WEIGHTS, STATE_TENSORS, STATE_FILE]
                                      if with_state else [])
    missing = [name for name in needed if not (folder / name).exists()]
    if missing:
        raise FileNotFoundError(f"checkpoint {folder} lacks {', '.join(missing)}")
    config = json.loads((folder / CONFIG_FILE).read_text())
    contents = CheckpointContents(
        config=config_from_dict(config["policy"], config.get("class", DEFAULT_POLICY_CLASS)),
        normalizer=Normalizer.from_dict(config["normalizer"]),
        ema_weights=load_file(str(folder / POLICY_WEIGHTS)),
        info=json.loads((folder / INFO_FILE).read_text()))
    if with_state:
        contents.model_weights = load_file(str(folder / MODEL_WEIGHTS))
        contents.state_tensors = load_file(str(folder / STATE_TENSORS))
        contents.state = json.loads((folder / STATE_FILE).read_text())
    return contents


def load_policy(checkpoint_dir: Path, device: str = "cpu") -> Policy:
    """The EMA policy of a checkpoint folder (of the class it names), in evaluation mode on
    ``device``, its parameters frozen.

    Frozen as the trainer's EMA model is: PyTorch picks some inference kernels by whether a
    parameter requires grad, even under ``no_grad`` (seen on AMD EPYC: actions 7e-8 apart with
    the same weights), so a loaded policy computes exactly what the EMA model it was saved from
    computes only when both agree on it. A policy for rollouts needs no gradients anyway.
    """
    contents = read_checkpoint(Path(checkpoint_dir))
    policy = build_policy(contents.config, contents.normalizer)
    policy.load_state_dict(contents.ema_weights)
    policy.requires_grad_(False)
    return policy.to(device).eval()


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
