"""The task-kind contract: the only glue between the platform (plan, store, runners) and the domain.

A task kind is a class with a name, a version, a pydantic ``Params`` model, the resources it
needs and a ``run`` method. It runs inside a worker (a local worker process or a Slurm job),
never touches the store, and talks to the coordinator only through its :class:`TaskContext`:

* ``ctx.workdir`` persists across attempts: checkpoints live there, so a retried or resumed
  task continues where the last attempt stopped;
* ``ctx.output_dir`` is a staging folder inside the workdir; when ``run`` returns, the executor
  writes a checksum manifest and renames it atomically to ``artifacts/<kind>/<task_id>``;
* ``ctx.progress``, ``ctx.metric`` and ``ctx.record`` append events to ``events.jsonl`` in the
  workdir, which the coordinator (the only writer of the store) reads and records. Records are
  keyed, so an event written twice (after a resume) is stored once.
"""

from __future__ import annotations

import json
import time
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from pydantic import BaseModel, ConfigDict

from cotrainctl.fsutil import atomic_write_json
from cotrainctl.workdir import EVENTS_FILE, MANIFEST_FILE, PROGRESS_FILE  # noqa: F401

P = TypeVar("P", bound="TaskParams")

#: what a kind's outputs are (``TaskKind.produces``): the platform finds the kinds whose
#: outputs it handles through these names (``tasks.registry.kinds_producing``)
#: a policy: ``checkpoints/<step>/`` folders that evaluations choose from, exported and recorded
POLICY = "policy"
#: an evaluation of a policy (its ``policy`` input): trials per checkpoint, a best checkpoint
EVALUATION = "evaluation"
#: an episode dataset (a zarr store) that trainings read and ``export-dataset`` writes out
DATASET = "dataset"
#: an analysis of a policy or of a cell (probes, attribution, α searches) that reports read
ANALYSIS = "analysis"
OUTPUTS = (POLICY, EVALUATION, DATASET, ANALYSIS)


class Resources(BaseModel):
    """What one task asks of a runner."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    cpus: int = 1
    gpus: int = 0
    memory_gb: float = 2.0
    time_min: int = 60


def device_gpus(device: str) -> int:
    """The GPUs a task on torch device ``device`` asks for: one on CUDA (``cuda``,
    ``cuda:1``), none elsewhere."""
    return 1 if device.startswith("cuda") else 0


@dataclass(frozen=True)
class WorkEstimate:
    """How much work one task is, for cost forecasts (``cotrainctl cost``).

    ``units`` of work (training steps, rollout trials × checkpoints, demonstrations); the
    seconds one unit takes are fitted from the store's finished tasks of the same kind and
    ``group`` (e.g. preset, observations, device); ``prior_s`` per unit stands in where the
    store has none.
    """

    units: float = 1.0
    group: tuple[Any, ...] = ()
    prior_s: float = 60.0


class TaskParams(BaseModel):
    """Base of every kind's params: strict, frozen, JSON-serialisable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


@dataclass(frozen=True)
class InputArtifact:
    """One finished input of a task, as the task sees it.

    ``checksums`` (path → (sha256, bytes)) and ``finished_at`` are what the store recorded
    when the input's task succeeded; the coordinator hands them over with the input so a
    worker without store access checks the input against the store, not only against its own
    ``MANIFEST.json`` (``tasks.execute.verify_inputs``). None: nothing recorded (an input
    handed in by hand, a store from before).
    """

    role: str
    task_id: str
    kind: str
    params: Mapping[str, Any]
    path: Path
    checksums: Mapping[str, tuple[str, int]] | None = field(default=None, repr=False,
                                                            compare=False)
    finished_at: float | None = field(default=None, compare=False)

    def manifest(self) -> dict[str, Any]:
        """The input's checksum manifest (written last by the executor)."""
        return json.loads((self.path / MANIFEST_FILE).read_text())


@dataclass
class TaskContext:
    """What a running task may use. Everything it reports goes through here."""

    task_id: str
    kind: str
    workdir: Path
    output_dir: Path
    inputs: dict[str, InputArtifact]
    resources: Resources
    attempt: int = 1
    _events: Any = field(default=None, repr=False)
    _last_progress: float = field(default=0.0, repr=False)

    # -- events -------------------------------------------------------------------------------
    def _emit(self, event: dict[str, Any]) -> None:
        if self._events is None:
            self._events = open(self.workdir / EVENTS_FILE, "a", buffering=1)  # noqa: SIM115
        self._events.write(json.dumps(event, separators=(",", ":")) + "\n")

    def metric(self, name: str, value: float, step: int = 0) -> None:
        """Record a scalar (loss at a step, offline metric of a checkpoint, …)."""
        self._emit({"type": "metric", "name": name, "step": int(step), "value": float(value)})

    def record(self, table: str, key: str, data: Mapping[str, Any]) -> None:
        """Record one keyed row of a kind-specific table (e.g. ``trials``), idempotent by key."""
        self._emit({"type": "record", "table": table, "key": key, "data": dict(data)})

    def progress(self, done: float, total: float, **info: Any) -> None:
        """Report progress; also the task's heartbeat. Cheap: rate-limited to 4 writes/s."""
        now = time.time()
        if now - self._last_progress < 0.25 and done < total:
            return
        self._last_progress = now
        payload = {"done": done, "total": total, "time": now, "info": info}
        atomic_write_json(self.workdir / PROGRESS_FILE, payload)

    def input(self, role: str) -> InputArtifact:
        """The input with this role; a clear error if the plan gave none."""
        try:
            return self.inputs[role]
        except KeyError:
            have = ", ".join(sorted(self.inputs)) or "none"
            raise KeyError(f"task {self.task_id} has no input '{role}' (inputs: {have})") from None

    def close(self) -> None:
        if self._events is not None:
            self._events.close()
            self._events = None


@dataclass
class TaskResult:
    """What ``run`` returns: a small JSON summary stored with the task."""

    summary: dict[str, Any] = field(default_factory=dict)


class TaskKind(ABC):
    """A kind of work. Subclasses set ``name``, ``version`` and ``Params`` and implement ``run``.

    Contract:
      * ``run`` is idempotent and resumable from ``ctx.workdir``;
      * it writes final outputs only under ``ctx.output_dir``;
      * it never imports the store, the runners, the planner or the CLI.
    Bump ``version`` when the outputs for the same params change: it is part of the task id.
    ``produces`` names what its outputs are (:data:`OUTPUTS`): garbage collection, export,
    ``record``, results and the dashboard find policies, evaluations and datasets by it.
    """

    name: ClassVar[str]
    version: ClassVar[int] = 1
    Params: ClassVar[type[TaskParams]]
    produces: ClassVar[frozenset[str]] = frozenset()
    #: what one task of the kind asks for whatever its params (the default :meth:`resources`)
    slot: ClassVar[Resources] = Resources()

    @classmethod
    def params_of(cls, params: TaskParams, expected: type[P] | None = None) -> P:
        """``params`` as this kind's ``Params`` (or ``expected``, a subclass of it): the one
        downcast every kind uses; a ``TypeError`` names both classes when it is another."""
        wanted = expected or cls.Params
        if not isinstance(params, wanted):
            raise TypeError(f"task kind '{cls.name}' expects {wanted.__name__}, "
                            f"got {type(params).__name__}")
        return params  # type: ignore[return-value]

    @classmethod
    def plan_params(cls, values: Mapping[str, Any]) -> dict[str, Any]:
        """The params a planner stores for ``values``: validated by ``Params`` (a
        ``pydantic.ValidationError`` otherwise) and returned as JSON-ready data, with only the
        fields ``values`` names, so a field the planner leaves out keeps the task ids of plans
        made before the field existed."""
        return cls.Params.model_validate(dict(values)).model_dump(mode="json", exclude_unset=True)

    def resources(self, params: TaskParams) -> Resources:
        """Resources one task of this kind needs: its :attr:`slot`, unless the kind computes
        them from ``params``. Runner profiles may override per kind."""
        return self.slot

    def estimate(self, params: TaskParams, inputs: Mapping[str, Mapping[str, Any]],
                 ) -> WorkEstimate:
        """The work one task is (``inputs``: role → the input task's params). The default
        counts the task as one unit whose prior is half its time limit."""
        return WorkEstimate(prior_s=self.resources(params).time_min * 60 / 2)

    @abstractmethod
    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        """Do the work."""
