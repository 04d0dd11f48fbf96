"""Experiment trackers: a training's scalars in TensorBoard, MLflow or Weights & Biases too.

The store's metrics (``train_loss`` every ``log_every`` steps, the offline metrics at each
checkpoint: what reports, ``cotrainctl results`` and the dashboard read) are always recorded
and stay the source of truth. Trackers are extra, chosen per run and never part of a task's
identity: ``cotrainctl run … --tracker tensorboard``, ``COTRAINCTL_TRACKERS=tensorboard,mlflow``
or ``trackers:`` in a runner profile (``docs/tracking.md``).

Every backend writes into the training's work folder, beside its checkpoints, and nothing
leaves the machine unless the user asks for it (``MLFLOW_TRACKING_URI``, ``WANDB_MODE``):

=============  ========================================  =====================================
tracker        files (under ``<store>/work/<task id>/``)  needs
=============  ========================================  =====================================
tensorboard    ``tb/<run name>/events.out.tfevents.*``   ``pip install 'cotrainctl[trackers]'``
mlflow         ``mlruns/mlflow.db`` (SQLite), artifacts   ``pip install 'cotrainctl[mlflow]'``
wandb          ``wandb/offline-run-*`` (offline mode)     ``pip install 'cotrainctl[wandb]'``
=============  ========================================  =====================================

A :class:`Tracker` is started once per training task with its run name, its config (the
task's params and the cell's coordinates) and tags, gets :meth:`Tracker.log_scalars` at every
log interval and checkpoint, and is finished at the end. This module imports neither torch
nor any tracker package at import time: :func:`check_trackers` only looks the packages up, so
that ``cotrainctl run`` refuses a missing one before any work starts.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import os
import re
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

#: the trackers a task logs to (comma-separated names); set by the runner from ``--tracker``,
#: the coordinator's own environment or the runner profile
TRACKERS_ENV = "COTRAINCTL_TRACKERS"
#: the sweep the coordinator runs: the group (W&B) and experiment (MLflow) of the runs
SWEEP_ENV = "COTRAINCTL_SWEEP"
#: what ``--tracker none`` / ``COTRAINCTL_TRACKERS=none`` say: no tracker at all
NONE = "none"


class TrackerError(ValueError):
    """An unknown tracker name, or a tracker whose package is not installed."""


@dataclass(frozen=True)
class BackendInfo:
    """One tracker backend: its package (looked up, not imported, before a run) and extra."""

    name: str
    module: str
    extra: str
    #: where its files go, relative to the task's work folder
    folder: str
    description: str


BACKENDS: dict[str, BackendInfo] = {
    "tensorboard": BackendInfo("tensorboard", "tensorboard", "trackers", "tb",
                               "TensorBoard event files (torch.utils.tensorboard)"),
    "mlflow": BackendInfo("mlflow", "mlflow", "mlflow", "mlruns",
                          "an MLflow run in a local SQLite store"),
    "wandb": BackendInfo("wandb", "wandb", "wandb", "wandb",
                         "a Weights & Biases run, offline unless WANDB_MODE says otherwise"),
}


def parse_trackers(values: str | Iterable[str] | None) -> list[str]:
    """Tracker names from ``"a,b"`` or ``["a", "b,c"]``: known names, in order, once each.

    ``none`` (alone) means no tracker; an empty text too.

    Raises:
        TrackerError: a name that is not a tracker (the message lists the known ones).
    """
    if values is None:
        return []
    items = [values] if isinstance(values, str) else list(values)
    names: list[str] = []
    for item in items:
        for name in re.split(r"[,\s]+", str(item).strip().lower()):
            if name and name not in names:
                names.append(name)
    if NONE in names:
        if len(names) > 1:
            raise TrackerError(f"tracker '{NONE}' cannot be combined with others; got "
                               f"{', '.join(names)}")
        return []
    unknown = [name for name in names if name not in BACKENDS]
    if unknown:
        raise TrackerError(f"unknown tracker {', '.join(repr(n) for n in unknown)}; known: "
                           f"{', '.join(sorted(BACKENDS))} (or '{NONE}')")
    return names


def _installed(module: str) -> bool:
    if module in sys.modules:  # a module set to None in sys.modules cannot be imported
        return sys.modules[module] is not None
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def missing_packages(names: Sequence[str]) -> list[str]:
    """One line per tracker of ``names`` whose package is not installed here."""
    problems = []
    for name in names:
        info = BACKENDS[name]
        if not _installed(info.module):
            problems.append(f"tracker '{name}' needs the '{info.module}' package, which is not "
                            f"installed: pip install 'cotrainctl[{info.extra}]'")
    return problems


def check_trackers(values: str | Iterable[str] | None) -> list[str]:
    """:func:`parse_trackers`, then every tracker's package must be installed.

    Raises:
        TrackerError: an unknown name or a missing package (one line per problem).
    """
    names = parse_trackers(values)
    problems = missing_packages(names)
    if problems:
        raise TrackerError("\n".join(problems))
    return names


def resolve_trackers(chosen: Sequence[str] | None, environ: Mapping[str, str],
                     profile: Sequence[str] | None = None) -> list[str]:
    """The trackers of a run: ``chosen`` (``--tracker``) if given, else ``$COTRAINCTL_TRACKERS``
    if set, else the runner profile's ``trackers``; checked by :func:`check_trackers`."""
    if chosen:
        return check_trackers(chosen)
    if TRACKERS_ENV in environ:
        return check_trackers(environ[TRACKERS_ENV])
    return check_trackers(profile)


def trackers_from_env(environ: Mapping[str, str] | None = None) -> list[str]:
    """The trackers a task was asked to log to (``$COTRAINCTL_TRACKERS``), checked."""
    env = os.environ if environ is None else environ
    return check_trackers(env.get(TRACKERS_ENV))


# -- the protocol --------------------------------------------------------------------------------
class Tracker(Protocol):
    """Where a training's scalars go besides the store."""

    def start(self, run_name: str, config: Mapping[str, Any], tags: Mapping[str, str]) -> None:
        """Open (or resume) the run: once, before the first :meth:`log_scalars`."""

    def log_scalars(self, step: int, values: Mapping[str, float]) -> None:
        """Record scalars (``train/loss``, ``eval/test_loss``, …) at an optimizer step."""

    def finish(self, *, failed: bool = False) -> None:
        """Flush and close the run (``failed``: the training raised)."""


def run_slug(run_name: str) -> str:
    """``run_name`` as one path component (TensorBoard names a run by its folder)."""
    slug = re.sub(r"[^A-Za-z0-9._=+-]+", "_", run_name).strip("._")
    return slug[:120] or "run"


def _scalar(value: Any) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number


class TensorBoardTracker:
    """Event files under ``<root>/tb/<run name>``; the config as hyperparameters and text.

    The writer opens at the first scalars: a resumed training (a new attempt in the same work
    folder) purges the earlier attempt's events from that step on (``purge_step``), so that
    the curves do not double back over the steps trained again.
    """

    name = "tensorboard"

    def __init__(self, root: Path) -> None:
        self.root = Path(root) / BACKENDS["tensorboard"].folder
        self.writer: Any = None
        self.logdir: Path | None = None
        self._config: dict[str, Any] = {}
        self._tags: dict[str, str] = {}

    def start(self, run_name: str, config: Mapping[str, Any], tags: Mapping[str, str]) -> None:
        self.logdir = self.root / run_slug(run_name)
        self._config, self._tags = dict(config), dict(tags)

    def _open(self, step: int) -> Any:
        from torch.utils.tensorboard import SummaryWriter
        from torch.utils.tensorboard.summary import hparams

        assert self.logdir is not None, "start() first"
        resumed = self.logdir.is_dir() and any(self.logdir.glob("events.out.tfevents.*"))
        self.writer = SummaryWriter(log_dir=str(self.logdir),
                                    purge_step=step if resumed else None)
        if not resumed:
            flat = {k: v for k, v in self._config.items()
                    if isinstance(v, (int, float, str, bool))}
            metrics = {tag: 0.0 for tag in ("eval/test_loss", "eval/action_mse", "train/loss")}
            for summary in hparams(flat, metrics):
                self.writer.file_writer.add_summary(summary)
            self.writer.add_text("config", _markdown_table({**self._tags, **self._config}), 0)
        return self.writer

    def log_scalars(self, step: int, values: Mapping[str, float]) -> None:
        writer = self.writer or self._open(step)
        wall = time.time()
        for tag, value in values.items():
            number = _scalar(value)
            if number is not None:
                writer.add_scalar(tag, number, step, walltime=wall)
        writer.flush()

    def finish(self, *, failed: bool = False) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def _markdown_table(values: Mapping[str, Any]) -> str:
    rows = [f"| {key} | {json.dumps(value) if not isinstance(value, str) else value} |"
            for key, value in values.items()]
    return "\n".join(["| key | value |", "|---|---|", *rows])


class MlflowTracker:
    """An MLflow run in ``<root>/mlruns/mlflow.db`` (a local SQLite store; MLflow 3 keeps the
    plain-folder store in maintenance only), or in ``$MLFLOW_TRACKING_URI`` when set.

    The experiment is the sweep (``$COTRAINCTL_SWEEP``; ``$MLFLOW_EXPERIMENT_NAME`` wins); the
    run id is kept in ``<root>/mlruns/run_id`` so that a resumed training continues its run.
    """

    name = "mlflow"

    def __init__(self, root: Path) -> None:
        self.folder = Path(root) / BACKENDS["mlflow"].folder
        self.client: Any = None
        self.run_id: str | None = None

    def tracking_uri(self) -> str:
        return os.environ.get("MLFLOW_TRACKING_URI") or \
            f"sqlite:///{(self.folder / 'mlflow.db').resolve()}"

    def start(self, run_name: str, config: Mapping[str, Any], tags: Mapping[str, str]) -> None:
        from mlflow.entities import Param
        from mlflow.tracking import MlflowClient

        self.folder.mkdir(parents=True, exist_ok=True)
        self.client = MlflowClient(tracking_uri=self.tracking_uri())
        experiment = (os.environ.get("MLFLOW_EXPERIMENT_NAME")
                      or os.environ.get(SWEEP_ENV) or "cotrainctl")
        found = self.client.get_experiment_by_name(experiment)
        if found is not None:
            experiment_id = found.experiment_id
        else:
            artifacts = (self.folder / "artifacts").resolve().as_uri()
            experiment_id = self.client.create_experiment(experiment,
                                                          artifact_location=artifacts)
        id_file = self.folder / "run_id"
        if id_file.is_file():
            try:
                self.run_id = self.client.get_run(id_file.read_text().strip()).info.run_id
            except Exception:  # the run is not in this store (another tracking URI)
                self.run_id = None
        if self.run_id is not None:
            self.client.update_run(self.run_id, status="RUNNING")
            return
        run = self.client.create_run(experiment_id, run_name=run_name, tags=dict(tags))
        self.run_id = run.info.run_id
        id_file.write_text(self.run_id)
        params = [Param(str(k), str(v)[:6000]) for k, v in config.items()]
        for start in range(0, len(params), 100):  # MLflow takes at most 100 params a batch
            self.client.log_batch(self.run_id, params=params[start:start + 100])

    def log_scalars(self, step: int, values: Mapping[str, float]) -> None:
        from mlflow.entities import Metric

        assert self.client is not None and self.run_id is not None, "start() first"
        stamp = int(time.time() * 1000)
        metrics = [Metric(tag, number, stamp, int(step)) for tag, value in values.items()
                   if (number := _scalar(value)) is not None and math.isfinite(number)]
        if metrics:
            self.client.log_batch(self.run_id, metrics=metrics)

    def finish(self, *, failed: bool = False) -> None:
        if self.client is not None and self.run_id is not None:
            self.client.set_terminated(self.run_id, status="FAILED" if failed else "FINISHED")
            self.client = None


class WandbTracker:
    """A W&B run under ``<root>/wandb``: ``mode="offline"`` unless ``$WANDB_MODE`` is set
    (``wandb sync <root>/wandb/offline-run-*`` uploads it later). Project ``cotrainctl``
    (``$WANDB_PROJECT`` wins), group: the sweep; the run id follows from the work folder, so
    a resumed training continues its run."""

    name = "wandb"

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.run: Any = None

    def run_id(self, run_name: str) -> str:
        where = hashlib.sha256(str(self.root.resolve()).encode()).hexdigest()[:8]
        return re.sub(r"[^A-Za-z0-9_-]+", "-", run_name)[:40].strip("-") + f"-{where}"

    def start(self, run_name: str, config: Mapping[str, Any], tags: Mapping[str, str]) -> None:
        import wandb

        self.root.mkdir(parents=True, exist_ok=True)
        self.run = wandb.init(
            project=os.environ.get("WANDB_PROJECT") or "cotrainctl",
            name=run_name, id=self.run_id(run_name), resume="allow",
            group=os.environ.get(SWEEP_ENV) or None,
            job_type=str(tags.get("kind", "train")),
            config=dict(config), tags=[f"{k}={v}"[:64] for k, v in tags.items()],
            dir=str(self.root), mode=os.environ.get("WANDB_MODE") or "offline",
            settings=wandb.Settings(console="off"),
        )

    def log_scalars(self, step: int, values: Mapping[str, float]) -> None:
        assert self.run is not None, "start() first"
        numbers = {tag: number for tag, value in values.items()
                   if (number := _scalar(value)) is not None}
        self.run.log(numbers, step=int(step))

    def finish(self, *, failed: bool = False) -> None:
        if self.run is not None:
            self.run.finish(exit_code=1 if failed else 0)
            self.run = None


_CLASSES: dict[str, type] = {"tensorboard": TensorBoardTracker, "mlflow": MlflowTracker,
                             "wandb": WandbTracker}


class Trackers:
    """Several trackers as one (none at all is fine: every call does nothing)."""

    def __init__(self, trackers: Sequence[Tracker] = ()) -> None:
        self.trackers = list(trackers)

    def __bool__(self) -> bool:
        return bool(self.trackers)

    def start(self, run_name: str, config: Mapping[str, Any], tags: Mapping[str, str]) -> None:
        for tracker in self.trackers:
            tracker.start(run_name, config, tags)

    def log_scalars(self, step: int, values: Mapping[str, float]) -> None:
        for tracker in self.trackers:
            tracker.log_scalars(step, values)

    def finish(self, *, failed: bool = False) -> None:
        errors = []
        for tracker in self.trackers:
            try:
                tracker.finish(failed=failed)
            except Exception as error:  # close every tracker, then report the first error
                errors.append(error)
        if errors:
            raise errors[0]


def open_trackers(names: Sequence[str], root: Path) -> Trackers:
    """The trackers ``names`` writing under ``root`` (a task's work folder), not started.

    Raises:
        TrackerError: an unknown name or a missing package (:func:`check_trackers`).
    """
    return Trackers([_CLASSES[name](Path(root)) for name in check_trackers(names)])


__all__ = ["BACKENDS", "NONE", "SWEEP_ENV", "TRACKERS_ENV", "BackendInfo", "MlflowTracker",
           "TensorBoardTracker", "Tracker", "TrackerError", "Trackers", "WandbTracker",
           "check_trackers", "missing_packages", "open_trackers", "parse_trackers",
           "resolve_trackers", "run_slug", "trackers_from_env"]
