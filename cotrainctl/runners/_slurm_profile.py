"""The Slurm runner profile (``runners/slurm.yaml``) and how it turns a task into a job request.

Kept free of submitit and subprocess calls so that loading and validating a profile is cheap.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from cotrainctl.errors import UsageError
from cotrainctl.tasks.base import Resources

#: sbatch options the runner sets itself; a profile may not override them in ``extra_sbatch``.
RUNNER_OWNED_OPTIONS = frozenset(
    {
        "array",
        "output",
        "error",
        "open-mode",
        "signal",
        "job-name",
        "partition",
        "account",
        "qos",
        "time",
        "cpus-per-task",
        "mem",
        "gres",
        "nodes",
        "ntasks-per-node",
        "wrap",
    }
)


class ResourceOverride(BaseModel):
    """Fields that replace a task's own resource request; ``None`` keeps the task's value."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    cpus: int | None = Field(default=None, ge=1)
    gpus: int | None = Field(default=None, ge=0)
    memory_gb: float | None = Field(default=None, gt=0)
    time_min: int | None = Field(default=None, ge=1)
    partition: str | None = None
    qos: str | None = None


class SlurmProfile(BaseModel):
    """A Slurm runner profile. Every field is optional; unknown fields are errors.

    Resource precedence for one task: ``kinds[<kind>]`` over the profile's top-level
    ``cpus``/``gpus``/``memory_gb``/``time_min`` over what the task kind asks for.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    type: Literal["slurm"] = "slurm"
    partition: str | None = None
    account: str | None = None
    qos: str | None = None
    cpus: int | None = Field(default=None, ge=1)
    gpus: int | None = Field(default=None, ge=0)
    gpu_type: str | None = None
    memory_gb: float | None = Field(default=None, gt=0)
    time_min: int | None = Field(default=None, ge=1)
    extra_sbatch: tuple[str, ...] = ()
    setup: tuple[str, ...] = ()
    kinds: dict[str, ResourceOverride] = Field(default_factory=dict)
    array_parallelism: int = Field(default=64, ge=1)
    max_array_size: int = Field(default=1000, ge=1)
    folder: str = "slurm"
    job_name: str = Field(default="cotrain", min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    python: str | None = None
    signal_delay_s: int = Field(default=120, ge=10)
    max_requeues: int = Field(default=3, ge=0)
    use_srun: bool = True
    log_tail_lines: int = Field(default=20, ge=1)
    unknown_grace_s: float = Field(default=120.0, ge=0)
    lease_s: float = Field(default=120.0, gt=0)
    poll_interval_s: float = Field(default=10.0, ge=0)
    #: experiment trackers of the trainings when neither ``--tracker`` nor
    #: ``$COTRAINCTL_TRACKERS`` says (``docs/tracking.md``)
    trackers: tuple[str, ...] | None = None

    @field_validator("trackers", mode="before")
    @classmethod
    def _trackers(cls, value: Any) -> Any:
        from cotrainctl.runners.local import profile_trackers

        return profile_trackers(value)

    @field_validator("extra_sbatch", mode="before")
    @classmethod
    def _list_to_tuple(cls, value: Any) -> Any:
        return tuple(value) if isinstance(value, list) else value

    @field_validator("setup", mode="before")
    @classmethod
    def _setup_to_tuple(cls, value: Any) -> Any:
        return tuple(value) if isinstance(value, list) else value

    @field_validator("extra_sbatch")
    @classmethod
    def _check_extra_sbatch(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for line in value:
            parse_sbatch_line(line)
        return value

    def sbatch_options(self) -> dict[str, str | bool]:
        """``extra_sbatch`` as submitit's ``additional_parameters`` (option name → value)."""
        return dict(parse_sbatch_line(line) for line in self.extra_sbatch)

    def folder_path(self, store_root: Path) -> Path:
        """Where submitit keeps job scripts, pickles and logs: under the store root if relative."""
        folder = Path(self.folder).expanduser()
        return folder if folder.is_absolute() else Path(store_root) / folder


def parse_sbatch_line(line: str) -> tuple[str, str | bool]:
    """``"#SBATCH --constraint=a100"`` or ``"--constraint=a100"`` → ``("constraint", "a100")``.

    Raises:
        ValueError: the line is not a long sbatch option, or names an option the runner sets.
    """
    text = line.strip()
    if text.startswith("#SBATCH"):
        text = text[len("#SBATCH") :].strip()
    if not text.startswith("--") or len(text) < 3 or " " in text.split("=", 1)[0]:
        raise ValueError(
            f"extra_sbatch: '{line}' is not a long sbatch option; "
            "write e.g. '--constraint=a100' or '--exclusive'"
        )
    name, sep, value = text[2:].partition("=")
    name = name.strip()
    if name in RUNNER_OWNED_OPTIONS:
        raise ValueError(
            f"extra_sbatch: '--{name}' is set by the runner; use the profile field "
            f"instead (owned options: {', '.join(sorted(RUNNER_OWNED_OPTIONS))})"
        )
    return name, (value.strip() if sep else True)


def load_profile(fields: dict[str, Any]) -> SlurmProfile:
    """Validate profile fields (as read from YAML) into a :class:`SlurmProfile`.

    Raises:
        UsageError: one line per bad field, naming the field, the value and what is allowed.
    """
    try:
        return SlurmProfile.model_validate(fields)
    except ValidationError as error:
        problems = []
        for item in error.errors():
            where = ".".join(str(part) for part in item["loc"]) or "(profile)"
            given = item.get("input")
            problems.append(f"• {where}: {item['msg']}, got {given!r}")
        raise UsageError("invalid slurm runner profile:\n" + "\n".join(problems)) from None


@dataclass(frozen=True)
class JobRequest:
    """What one Slurm job asks for. Items with equal requests and kind share a job array."""

    kind: str
    partition: str | None
    account: str | None
    qos: str | None
    cpus: int
    gpus: int
    gpu_type: str | None
    memory_mb: int
    time_min: int

    def gres(self) -> str | None:
        """The ``--gres`` value, or None for a CPU job."""
        if self.gpus <= 0:
            return None
        return f"gpu:{self.gpu_type}:{self.gpus}" if self.gpu_type else f"gpu:{self.gpus}"

    def describe(self) -> str:
        """A one-line summary used in error messages."""
        parts = [
            f"cpus={self.cpus}",
            f"gpus={self.gpus}",
            f"mem={self.memory_mb}M",
            f"time={self.time_min}min",
            f"partition={self.partition or '(default)'}",
        ]
        if self.qos:
            parts.append(f"qos={self.qos}")
        if self.account:
            parts.append(f"account={self.account}")
        return ", ".join(parts)


def resolve_request(profile: SlurmProfile, kind: str, resources: Resources) -> JobRequest:
    """Combine a task's resources with the profile (see :class:`SlurmProfile` for precedence)."""
    override = profile.kinds.get(kind, ResourceOverride())

    def pick(name: str) -> Any:
        for source in (getattr(override, name), getattr(profile, name, None)):
            if source is not None:
                return source
        return getattr(resources, name)

    return JobRequest(
        kind=kind,
        partition=override.partition or profile.partition,
        account=profile.account,
        qos=override.qos or profile.qos,
        cpus=int(pick("cpus")),
        gpus=int(pick("gpus")),
        gpu_type=profile.gpu_type,
        memory_mb=max(1, int(round(float(pick("memory_gb")) * 1024))),
        time_min=int(pick("time_min")),
    )
