"""Runner profiles: YAML files under ``runners/`` that say where tasks run and with what."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import ValidationError

from cotrainctl.errors import RecipeError, UsageError
from cotrainctl.recipe.loader import format_validation_error, parse_yaml
from cotrainctl.runners.base import Runner
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.tasks.base import Resources

RUNNER_TYPES = ("local", "slurm")


#: the profile used when ``--runner`` is not given, if it exists (else built-in defaults)
DEFAULT_PROFILE = Path("runners/local.yaml")


def read_profile(path: str | Path | None) -> tuple[str, dict[str, Any]]:
    """(type, fields) of a profile; no path means ``runners/local.yaml`` or local defaults."""
    if path is None:
        if not DEFAULT_PROFILE.is_file():
            return "local", {}
        path = DEFAULT_PROFILE
    path = Path(path)
    try:
        text = path.read_text()
    except OSError:
        raise UsageError(f"{path}: no such runner profile (see runners/*.yaml)") from None
    data, source = parse_yaml(text, str(path))
    kind = data.get("type", "local")
    if kind not in RUNNER_TYPES:
        raise RecipeError([f"{source.where('type')}: type: must be one of "
                           f"{', '.join(RUNNER_TYPES)}, got {kind!r}"])
    data["__source__"] = source
    return kind, data


def load_runner(path: str | Path | None, store_root: Path) -> tuple[Runner, float]:
    """The runner a profile describes and the coordinator lease length it asks for."""
    kind, data = read_profile(path)
    source = data.pop("__source__", None)
    if kind == "slurm":
        from cotrainctl.runners.slurm import SlurmRunner

        runner = SlurmRunner.from_profile(data, store_root)
        return runner, float(data.get("lease_s", 120.0))
    try:
        profile = LocalProfile.model_validate(data)
    except ValidationError as exc:
        raise RecipeError(format_validation_error(exc, source, LocalProfile)) from None
    return LocalRunner(profile), profile.lease_s


def resources_for(kind: str, requested: Resources, overrides: dict[str, dict[str, Any]],
                  ) -> Resources:
    """A kind's resources with the profile's per-kind overrides applied."""
    extra = overrides.get(kind)
    if not extra:
        return requested
    return Resources.model_validate({**requested.model_dump(), **extra})
