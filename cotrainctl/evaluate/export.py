"""Policy bundles: one folder with everything needed to run a trained policy on a robot.

A bundle holds the checkpoint's weights (``policy.safetensors``), its config and normalizer
(``config.json``, with the normalizer also as ``normalizer.json``), the checkpoint info, a
``bundle.json`` (source, step, code version, horizons, SHA-256 of every file) and ``loader.py``:
a small module with ``load(device)`` and ``predict(obs) → actions``. The loader needs an
installed ``cotrainctl`` (it holds the model code) and nothing else: no store, no recipe, no
training output. Nothing in a bundle is pickled.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

from cotrainctl.errors import UsageError

BUNDLE_FILE = "bundle.json"
LOADER_FILE = "loader.py"
CHECKPOINT_FILES: tuple[str, ...] = ("config.json", "policy.safetensors", "checkpoint.json")

LOADER_SOURCE = '''"""Load this policy bundle and predict actions.

    import loader                          # or importlib from this folder
    actions = loader.predict(obs)          # obs: state/target (To, 3), cameras (To, H, W, 3) uint8

``predict`` returns the actions to execute now: (n_action_steps, 2) next pusher x, y targets
(or (B, n_action_steps, 2) for a batch), taken from the predicted chunk at the newest
observation. ``predict_chunk`` returns the whole predicted chunk. Needs ``cotrainctl``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
BUNDLE = json.loads((HERE / "bundle.json").read_text())
_policies = {}


def load(device: str = "cpu"):
    """The policy of this bundle on ``device`` (loaded once per device)."""
    if device not in _policies:
        from cotrainctl.train.checkpoint import load_policy

        _policies[device] = load_policy(HERE, device)
    return _policies[device]


def _batched(obs):
    arrays = {key: np.asarray(value) for key, value in obs.items()}
    single = arrays["state"].ndim == 2
    return ({key: value[None] for key, value in arrays.items()} if single else arrays), single


def predict_chunk(obs, *, device: str = "cpu", cfg_weight=None, seed=None):
    """The full predicted chunk: (horizon, 2), or (B, horizon, 2) for a batch."""
    import torch

    batch, single = _batched(obs)
    generator = None if seed is None else torch.Generator().manual_seed(int(seed))
    actions = np.asarray(load(device).predict_action(batch, cfg_weight=cfg_weight,
                                                     generator=generator))
    return actions[0] if single else actions


def predict(obs, *, device: str = "cpu", cfg_weight=None, seed=None):
    """The actions to execute now: (n_action_steps, 2), or (B, n_action_steps, 2)."""
    chunk = predict_chunk(obs, device=device, cfg_weight=cfg_weight, seed=seed)
    start = BUNDLE["n_obs_steps"] - 1
    return chunk[..., start:start + BUNDLE["n_action_steps"], :]
'''


def resolve_checkpoint(source: Path | str, step: str | int | None = None) -> Path:
    """The checkpoint folder to export: ``source`` itself, or a step (default: latest) of it.

    Raises:
        UsageError: when ``source`` holds no checkpoint or not the step asked for.
    """
    from cotrainctl.evaluate.selection import discover_checkpoints

    source = Path(source)
    if not source.exists():
        raise UsageError(f"{source}: no such checkpoint or training output folder")
    try:
        found = discover_checkpoints(source, "all" if step is not None else "latest")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if step is None:
        return next(iter(found.values()))
    if str(step) not in found:
        raise UsageError(f"{source}: no checkpoint for step {step}; steps: {', '.join(found)}")
    return found[str(step)]


def export_bundle(source: Path | str, out_dir: Path | str, *, step: str | int | None = None,
                  overwrite: bool = False) -> Path:
    """Write a self-contained policy bundle.

    Args:
        source: a checkpoint folder, or a train/finetune output folder (``checkpoints/<step>/``).
        out_dir: the bundle folder to create.
        step: which checkpoint of a training output (default: the latest).
        overwrite: replace an existing bundle folder.

    Returns:
        The bundle folder.

    Raises:
        UsageError: bad source, unknown step, or ``out_dir`` exists without ``overwrite``.
    """
    checkpoint = resolve_checkpoint(source, step)
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        if not overwrite:
            raise UsageError(f"{out_dir} exists and is not empty; pass overwrite (--force) to "
                             "replace it")
        shutil.rmtree(out_dir)
    missing = [name for name in CHECKPOINT_FILES if not (checkpoint / name).is_file()]
    if missing:
        raise UsageError(f"checkpoint {checkpoint} lacks {', '.join(missing)}")
    tmp = out_dir.with_name(f".{out_dir.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for name in CHECKPOINT_FILES:
        shutil.copy2(checkpoint / name, tmp / name)
    config = json.loads((checkpoint / "config.json").read_text())
    (tmp / "normalizer.json").write_text(json.dumps(config.get("normalizer", {}), indent=1))
    (tmp / LOADER_FILE).write_text(LOADER_SOURCE)
    (tmp / BUNDLE_FILE).write_text(json.dumps(_bundle_info(tmp, checkpoint, config), indent=1))
    if out_dir.exists():
        out_dir.rmdir()
    tmp.replace(out_dir)
    return out_dir


def _bundle_info(folder: Path, checkpoint: Path, config: dict[str, Any]) -> dict[str, Any]:
    from cotrainctl.train.checkpoint import code_version

    policy = config.get("policy", {})
    info = json.loads((checkpoint / "checkpoint.json").read_text())
    files = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
             for p in sorted(folder.iterdir()) if p.is_file()}
    return {"source": str(checkpoint.resolve()), "step": info.get("step"),
            "code_version": code_version(), "n_obs_steps": int(policy.get("n_obs_steps", 2)),
            "n_action_steps": int(policy.get("n_action_steps", 8)),
            "horizon": int(policy.get("horizon", 16)),
            "image_size": policy.get("image_size"), "cameras": policy.get("cameras"),
            "files": files}
