"""Policy bundles: one folder with everything needed to run a trained policy on a robot.

A bundle holds the checkpoint's weights (``policy.safetensors``), its config and normalizer
(``config.json``, with the normalizer also as ``normalizer.json``), the checkpoint info, the
policy's inference as a PyTorch program (``policy.pt2``), a ``bundle.json`` (source, step, code
version, horizons, inputs, SHA-256 of every file) and ``loader.py``: a small module with
``load(device)`` and ``predict(obs) → actions``. The loader needs torch and numpy only: no
cotrainctl, no diffusers, no Drake, no store, no recipe, no training output.

``policy.pt2`` is the package's own inference code, traced at export time with
:func:`torch.export.export` rather than copied or rewritten: observation encoders, the U-Net
and the whole DDIM loop (the schedule's steps and coefficients become constants), as a
function of the observations and the initial noise. The loader draws that noise the way
:meth:`DiffusionPolicy.predict_action` does (``torch.randn`` on the CPU, from a generator
seeded with ``seed``), so a bundle predicts what the checkpoint predicts for the same seed.
The program predicts one observation at a time (the loader runs a batch row by row, each
row with its slice of the batch's noise, as the model would); the guidance weight of a ``cfg``
policy is the config's, fixed at export. The program keeps weights as raw tensor data; the only pickles in a bundle are those
``torch.export.save`` writes for its own metadata, read back with torch's restricted loader.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import warnings
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from cotrainctl.errors import UsageError

BUNDLE_FILE = "bundle.json"
LOADER_FILE = "loader.py"
PROGRAM_FILE = "policy.pt2"
CHECKPOINT_FILES: tuple[str, ...] = ("config.json", "policy.safetensors", "checkpoint.json")

LOADER_SOURCE = '''"""Load this policy bundle and predict actions. Needs torch and numpy, nothing else.

    import loader                          # or importlib from this folder
    actions = loader.predict(obs)          # obs: state/target (To, 3), cameras (To, H, W, 3) uint8

``predict`` returns the actions to execute now: (n_action_steps, 2) next pusher x, y targets
(or (B, n_action_steps, 2) for a batch), taken from the predicted chunk at the newest
observation. ``predict_chunk`` returns the whole predicted chunk. ``bundle.json`` lists the
observations the policy needs (``inputs``); longer histories are cut to the newest To steps.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
BUNDLE = json.loads((HERE / "bundle.json").read_text())
_programs = {}


def load(device: str = "cpu"):
    """The policy's inference program on ``device`` (loaded once per device)."""
    if device not in _programs:
        program = torch.export.load(str(HERE / BUNDLE["program"]))
        if torch.device(device).type != "cpu":
            program = torch.export.passes.move_to_device_pass(program, device)
        _programs[device] = program.module()
    return _programs[device]


def _batched(obs):
    """Observation arrays as tensors (B, To, ...), checked against bundle.json; and whether
    the input was a single observation."""
    steps = BUNDLE["n_obs_steps"]
    tensors, single = {}, None
    for key, spec in BUNDLE["inputs"].items():
        if key not in obs:
            raise ValueError(f"observation lacks '{key}' (needs: {', '.join(BUNDLE['inputs'])})")
        value = np.asarray(obs[key])
        if single is None:
            single = value.ndim == len(spec["shape"]) + 1
        if single:
            value = value[None]
        if value.ndim != len(spec["shape"]) + 2 or list(value.shape[2:]) != spec["shape"] \\
                or value.shape[1] < steps:
            raise ValueError(f"observation '{key}' must have shape ({steps}, "
                             f"{', '.join(map(str, spec['shape']))}) or a batch of those; got "
                             f"{value.shape}")
        tensors[key] = torch.as_tensor(value[:, -steps:].astype(spec["dtype"]))
    return tensors, bool(single)


def predict_chunk(obs, *, device: str = "cpu", cfg_weight=None, seed=None):
    """The full predicted chunk: (horizon, 2), or (B, horizon, 2) for a batch."""
    if cfg_weight is not None and float(cfg_weight) != BUNDLE["cfg_weight"]:
        raise ValueError(f"this bundle samples with the guidance weight {BUNDLE['cfg_weight']} "
                         "it was exported with; export the policy again for another weight")
    tensors, single = _batched(obs)
    batch = next(iter(tensors.values())).shape[0]
    generator = None if seed is None else torch.Generator().manual_seed(int(seed))
    noise = torch.randn((batch, BUNDLE["horizon"], BUNDLE["action_dim"]), generator=generator,
                        device="cpu")
    program = load(device)
    rows = []
    with torch.no_grad():  # the program takes one observation at a time
        for row in range(batch):
            rows.append(program(noise[row:row + 1].to(device),
                                {k: v[row:row + 1].to(device) for k, v in tensors.items()}))
    actions = torch.cat(rows).cpu().numpy().astype(np.float32)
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
        UsageError: when ``source`` holds no checkpoint or not the step asked for, or when a
            checkpoint folder lacks a file or has a ``checkpoint.json`` that does not parse
            (the message names the file).
    """
    from cotrainctl.evaluate.selection import CHECKPOINTS_DIR, LATEST_NAMES, discover_checkpoints
    from cotrainctl.train.checkpoint import INFO_FILE, read_json

    source = Path(source)
    if not source.exists():
        raise UsageError(f"{source}: no such checkpoint or training output folder")
    if source.is_dir() and any((source / name).is_file() for name in CHECKPOINT_FILES):
        missing = [name for name in CHECKPOINT_FILES if not (source / name).is_file()]
        if missing:  # a checkpoint folder missing a file, not a training output
            raise UsageError(f"checkpoint {source} lacks {', '.join(missing)} ("
                             f"{source / missing[0]}: no such file); a checkpoint folder "
                             f"holds {', '.join(CHECKPOINT_FILES)}")
    # the checkpoint.json files discovery reads a step from: checked here, so that a corrupt
    # one is reported by name
    for folder in (source, *(root / name for root in (source, source / CHECKPOINTS_DIR)
                             for name in LATEST_NAMES)):
        if (folder / INFO_FILE).is_file():
            step_value = read_json(folder / INFO_FILE).get("step")
            if step_value is not None and (isinstance(step_value, bool) or not isinstance(
                    step_value, (int, str)) or not str(step_value).strip().isdigit()):
                raise UsageError(f"{folder / INFO_FILE}: 'step' must be a step number, got "
                                 f"{step_value!r}")
    try:
        found = discover_checkpoints(source, "all" if step is not None else "latest")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if step is None:
        return next(iter(found.values()))
    if str(step) not in found:
        raise UsageError(f"{source}: no checkpoint for step {step}; steps: {', '.join(found)}")
    return found[str(step)]


def first_nonfinite(weights: Mapping[str, Any]) -> str | None:
    """The name of the first tensor of ``weights`` holding a NaN or an infinity, or None.

    Integer and bool tensors hold no such values and are skipped.
    """
    import torch

    for name, tensor in weights.items():
        if (tensor.is_floating_point() or tensor.is_complex()) and \
                not bool(torch.isfinite(tensor).all()):
            return str(name)
    return None


def check_finite_weights(checkpoint: Path, *, allow_nonfinite: bool = False,
                         warn: Callable[[str], None] | None = None) -> None:
    """Refuse a checkpoint whose weights hold NaN or infinite values.

    Reads (and so checks) the whole checkpoint. With ``allow_nonfinite`` such weights are
    reported through ``warn`` (default: :func:`warnings.warn`) instead.

    Raises:
        UsageError: naming the weights file and the first non-finite tensor, unless
            ``allow_nonfinite``; or when a checkpoint file is corrupt.
    """
    from cotrainctl.train.checkpoint import POLICY_WEIGHTS, read_checkpoint

    bad = first_nonfinite(read_checkpoint(checkpoint).ema_weights)
    if bad is None:
        return
    message = (f"{checkpoint / POLICY_WEIGHTS}: tensor '{bad}' holds NaN or infinite values "
               "(a diverged training run?)")
    if not allow_nonfinite:
        raise UsageError(f"{message}; a bundle of it would predict garbage. Export a finite "
                         "checkpoint (another --step), or pass --allow-nonfinite to export it "
                         "anyway")
    (warn or warnings.warn)(f"{message}; exporting anyway (--allow-nonfinite)")


def export_bundle(source: Path | str, out_dir: Path | str, *, step: str | int | None = None,
                  overwrite: bool = False, allow_nonfinite: bool = False,
                  warn: Callable[[str], None] | None = None) -> Path:
    """Write a self-contained policy bundle.

    Args:
        source: a checkpoint folder, or a train/finetune output folder (``checkpoints/<step>/``).
        out_dir: the bundle folder to create.
        step: which checkpoint of a training output (default: the latest).
        overwrite: replace an existing bundle folder.
        allow_nonfinite: export weights that hold NaN or infinite values (after a warning
            through ``warn``) instead of refusing them.
        warn: where that warning goes (default: :func:`warnings.warn`).

    Returns:
        The bundle folder.

    Raises:
        UsageError: bad source, unknown step, ``out_dir`` exists without ``overwrite``, a
            missing, truncated or corrupt checkpoint file (named in the message), or
            non-finite weights without ``allow_nonfinite``.
    """
    from cotrainctl.train.checkpoint import CONFIG_FILE, read_json

    checkpoint = resolve_checkpoint(source, step)
    out_dir = Path(out_dir)
    missing = [name for name in CHECKPOINT_FILES if not (checkpoint / name).is_file()]
    if missing:
        raise UsageError(f"checkpoint {checkpoint} lacks {', '.join(missing)}")
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        if not overwrite:
            raise UsageError(f"{out_dir} exists and is not empty; pass overwrite (--force) to "
                             "replace it")
        if not is_bundle(out_dir):
            raise UsageError(f"{out_dir} is not a policy bundle (no {BUNDLE_FILE} written by "
                             "cotrainctl export): --force replaces only an earlier bundle; "
                             "give a new or empty folder")
    # every file checked (and the weights for NaN) before anything is written
    check_finite_weights(checkpoint, allow_nonfinite=allow_nonfinite, warn=warn)
    config = read_json(checkpoint / CONFIG_FILE)
    tmp = out_dir.with_name(f".{out_dir.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        for name in CHECKPOINT_FILES:
            shutil.copy2(checkpoint / name, tmp / name)
        (tmp / "normalizer.json").write_text(json.dumps(config.get("normalizer", {}), indent=1))
        program = export_program(checkpoint, tmp / PROGRAM_FILE)
        (tmp / LOADER_FILE).write_text(LOADER_SOURCE)
        (tmp / BUNDLE_FILE).write_text(json.dumps(
            {**_bundle_info(tmp, checkpoint, config), **program}, indent=1))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)  # no half-written bundle left behind
        raise
    # the old bundle goes only once the new one is complete: moved aside, replaced, removed
    old = out_dir.with_name(f".{out_dir.name}.old")
    if old.exists():
        shutil.rmtree(old)
    if out_dir.exists():
        out_dir.replace(old)
    tmp.replace(out_dir)
    shutil.rmtree(old, ignore_errors=True)
    return out_dir


def is_bundle(folder: Path) -> bool:
    """Whether ``folder`` is a bundle ``cotrainctl export`` wrote (its bundle.json and loader)."""
    try:
        info = json.loads((folder / BUNDLE_FILE).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and (folder / LOADER_FILE).is_file() and all(
        (folder / name).is_file() for name in CHECKPOINT_FILES)


def export_program(checkpoint: Path, path: Path) -> dict[str, Any]:
    """Trace the checkpoint's inference into ``path`` (``torch.export``); its bundle.json keys.

    The program maps (initial noise ``(1, horizon, action_dim)``, observations ``{key: (1, To,
    ...)}``) to the action chunk in world units ``(1, horizon, action_dim)``, exactly as
    :meth:`DiffusionPolicy.predict_action` computes it from the same noise.
    A policy that draws no noise (ACT decodes its chunk in one pass) leaves that input unused.
    """
    import torch

    from cotrainctl.train.checkpoint import load_policy

    policy = load_policy(checkpoint, "cpu")
    config = policy.config
    steps = config.n_obs_steps
    inputs: dict[str, dict[str, Any]] = {key: {"dtype": "float32", "shape": [3]}
                                         for key in config.lowdim_obs_keys}
    for camera in config.cameras:
        inputs[camera] = {"dtype": "uint8", "shape": [config.image_size, config.image_size, 3]}
    # one observation at a time: the tracer cannot keep the batch size free through
    # classifier-free guidance's split of a doubled batch, so the loader runs rows in turn
    obs = {key: torch.zeros((1, steps, *spec["shape"]), dtype=getattr(torch, spec["dtype"]))
           for key, spec in inputs.items()}
    noise = torch.zeros((1, config.horizon, config.action_dim))
    with torch.no_grad(), _fixed_schedule(policy), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer notes about constants and CPU-only weights
        program = torch.export.export(_inference(policy), (noise, obs))
        program.example_inputs = None  # the bundle keeps no sample data
        torch.export.save(program, str(path))
    return {"program": path.name, "inputs": inputs, "action_dim": config.action_dim,
            "cfg_weight": float(config.strategy.cfg_weight) if config.strategy.name == "cfg"
            else 0.0, "exported_with_torch": torch.__version__.split("+")[0]}


class _TorchWithNoise:
    """The ``torch`` module as the model module sees it while tracing: ``randn`` is the input.

    The model draws its initial noise with one ``torch.randn``; the traced program takes that
    noise as an input instead, so the loader can draw it from a seeded generator.
    """

    def __init__(self, torch_module: Any, noise: Any) -> None:
        self._torch, self._noise, self.calls = torch_module, noise, 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._torch, name)

    def randn(self, *args: Any, **kwargs: Any) -> Any:
        self.calls += 1
        if self.calls > 1:
            raise RuntimeError("the policy draws noise more than once per prediction; the "
                               "exported program supports the initial noise only")
        return self._noise


def _inference(policy: Any) -> Any:
    """``policy``'s prediction as a module of (noise, observations), in evaluation mode."""
    import torch

    class Inference(torch.nn.Module):
        """``DiffusionPolicy.predict_action`` with the initial noise as an input."""

        def __init__(self, policy: Any) -> None:
            super().__init__()
            self.policy = policy

        def forward(self, noise: Any, obs: dict[str, Any]) -> Any:
            from cotrainctl.policy import model as model_module

            policy = self.policy
            model_module.torch = _TorchWithNoise(torch, noise)  # type: ignore[assignment]
            try:
                cond, uncond = policy._inference_conditioning(obs)
                normalized = policy.sample(cond, uncond=uncond,
                                           cfg_weight=policy.config.strategy.cfg_weight)
            finally:
                model_module.torch = torch
            return policy.norm.unnormalize("action", normalized)

    return Inference(policy).eval()


@contextmanager
def _fixed_schedule(policy: Any) -> Iterator[None]:
    """The sampling schedule's timesteps as plain ints while tracing.

    The model sets the DDIM timesteps on every call; traced, they would be data the graph
    depends on. Set once here, outside the trace, they become constants of the program.
    """
    scheduler = getattr(policy, "sample_scheduler", None)
    if scheduler is None:  # a policy without a sampling schedule (ACT decodes in one pass)
        yield
        return
    scheduler.set_timesteps(policy.config.num_inference_steps)
    timesteps = scheduler.timesteps
    scheduler.timesteps = [int(t) for t in timesteps]
    scheduler.set_timesteps = lambda *args, **kwargs: None
    try:
        yield
    finally:
        del scheduler.set_timesteps  # the instance attribute: the class method shows again
        scheduler.timesteps = timesteps


def _bundle_info(folder: Path, checkpoint: Path, config: dict[str, Any]) -> dict[str, Any]:
    from cotrainctl.train.checkpoint import INFO_FILE, read_json
    from cotrainctl.version import code_version

    policy = config.get("policy", {})
    info = read_json(checkpoint / INFO_FILE)
    files = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
             for p in sorted(folder.iterdir()) if p.is_file()}
    return {"source": str(checkpoint.resolve()), "step": info.get("step"),
            "code_version": code_version(), "n_obs_steps": int(policy.get("n_obs_steps", 2)),
            "n_action_steps": int(policy.get("n_action_steps", 8)),
            "horizon": int(policy.get("horizon", 16)),
            "image_size": policy.get("image_size"), "cameras": policy.get("cameras"),
            "files": files}
