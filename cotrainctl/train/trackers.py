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

An evaluation task that finishes with trackers selected logs its success ± SE per checkpoint
into its policy's run (:func:`log_evaluation`); ``cotrainctl sync SWEEP --to NAME`` writes a
whole sweep from the store after the fact, one :class:`RunRecord` per policy
(:func:`write_run`).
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
from typing import Any, Literal, Protocol, get_args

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
            dir=str(self.root), mode=_wandb_mode(),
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


# -- evaluation results, and whole runs written after the fact ----------------------------------
#: the scalars of an evaluation, per checkpoint step (``eval/`` for simulated trials, ``real/``
#: for operator-judged ones): success rate, its SE sqrt(p(1-p)/n) (the report's), the counts
SUCCESS_KEYS = ("success_rate", "success_se", "successes", "trials")
#: the W&B x-axis of the success scalars (a resumed run's own ``_step`` restarts offline)
CHECKPOINT_STEP = "eval/checkpoint_step"
#: MLflow tag naming a run written by :func:`write_mlflow` (its deterministic run key)
RUN_KEY_TAG = "cotrainctl.run_key"
#: the suffix of the TensorBoard event file an evaluation adds to its policy's live run
EVAL_SUFFIX = ".eval"


@dataclass(frozen=True)
class VideoFile:
    """A recorded trial's video (a GIF the eval task wrote) at a checkpoint step."""

    step: int
    checkpoint: str
    trial: int
    path: Path

    @property
    def key(self) -> str:
        return f"videos/{self.checkpoint}/trial_{self.trial:04d}"


@dataclass
class RunRecord:
    """Everything one policy's tracker run holds, read back from the store.

    ``scalars``: step → tag → value (``train/loss``, ``eval/test_loss``, ``eval/success_rate``,
    …); ``key``: deterministic per sweep and policy (the W&B run id, MLflow's
    :data:`RUN_KEY_TAG`), so that writing a record twice replaces or skips, never duplicates.
    """

    sweep: str
    key: str
    name: str
    kind: str
    config: dict[str, Any]
    tags: dict[str, str]
    scalars: dict[int, dict[str, float]]
    videos: list[VideoFile]
    summary: dict[str, Any]


def success_scalars(per_checkpoint: Mapping[str, Mapping[str, Any]],
                    prefix: str = "eval") -> dict[int, dict[str, float]]:
    """Step → ``<prefix>/success_rate``, ``…_se`` (sqrt(p(1-p)/n), as the report's Success per
    checkpoint), ``…/successes``, ``…/trials`` for every numbered checkpoint with trials."""
    from cotrainctl.rates import standard_error

    rows: dict[int, dict[str, float]] = {}
    for name, entry in per_checkpoint.items():
        n = int(entry.get("n", 0) or 0)
        if not str(name).isdigit() or n <= 0:
            continue
        wins = int(entry.get("successes", 0) or 0)
        rows[int(name)] = {f"{prefix}/success_rate": wins / n,
                           f"{prefix}/success_se": standard_error(wins, n),
                           f"{prefix}/successes": float(wins), f"{prefix}/trials": float(n)}
    return rows


def eval_videos(folder: Path, latest_step: int | None = None) -> list[VideoFile]:
    """The trial videos an eval task wrote under its output ``folder`` (``videos/<checkpoint>/
    trial_<n>.gif``); ``latest`` is given ``latest_step`` (skipped without it)."""
    found = []
    for path in sorted(Path(folder).glob("videos/*/trial_*.gif")):
        checkpoint = path.parent.name
        step = int(checkpoint) if checkpoint.isdigit() else latest_step
        match = re.fullmatch(r"trial_(\d+)", path.stem)
        if step is not None and match:
            found.append(VideoFile(step, checkpoint, int(match.group(1)), path))
    return found


def _finite_values(values: Mapping[str, Any]) -> dict[str, float]:
    return {tag: number for tag, value in values.items()
            if (number := _scalar(value)) is not None and math.isfinite(number)}


# TensorBoard --------------------------------------------------------------------------------
def _write_events(logdir: Path, scalars: Mapping[int, Mapping[str, float]], *,
                  suffix: str = "", texts: Mapping[str, str] | None = None,
                  hparams_of: tuple[Mapping[str, Any], Sequence[str]] | None = None) -> None:
    """One event file in ``logdir`` holding ``scalars`` in step order; earlier files with the
    same ``suffix`` (all of them without one) are removed first: rewriting replaces, never
    doubles the points."""
    from torch.utils.tensorboard import SummaryWriter
    from torch.utils.tensorboard.summary import hparams

    logdir.mkdir(parents=True, exist_ok=True)
    for old in logdir.glob("events.out.tfevents.*"):
        if old.name.endswith(suffix):  # no suffix: every event file of the folder
            old.unlink()
    writer = SummaryWriter(log_dir=str(logdir), filename_suffix=suffix)
    try:
        if hparams_of is not None:
            flat = {k: v for k, v in hparams_of[0].items()
                    if isinstance(v, (int, float, str, bool))}
            for summary in hparams(flat, {tag: 0.0 for tag in hparams_of[1]}):
                writer.file_writer.add_summary(summary)  # type: ignore[attr-defined]
        for tag, text in (texts or {}).items():
            writer.add_text(tag, text, 0)
        for step in sorted(scalars):
            for tag, value in _finite_values(scalars[step]).items():
                writer.add_scalar(tag, value, step)
    finally:
        writer.close()


def write_tensorboard(record: RunRecord, out: Path) -> Path:
    """``record`` as TensorBoard run ``<out>/<sweep>/<run name>``; rewritten on a second call.

    Videos are not embedded (``add_video`` needs moviepy): the text tab lists their files.
    """
    logdir = Path(out) / run_slug(record.sweep) / run_slug(record.name)
    texts = {"config": _markdown_table({**record.tags, **record.config})}
    if record.videos:
        texts["videos"] = "\n".join(f"- step {v.step}, trial {v.trial}: `{v.path}`"
                                    for v in record.videos)
    metrics = ("eval/success_rate", "eval/success_se", "eval/test_loss", "train/loss")
    _write_events(logdir, record.scalars, texts=texts, hparams_of=(record.config, metrics))
    return logdir


# MLflow -------------------------------------------------------------------------------------
def mlflow_client(tracking_uri: str) -> Any:
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=tracking_uri)


def _mlflow_experiment(client: Any, name: str, artifacts: Path | None) -> str:
    found = client.get_experiment_by_name(name)
    if found is not None:
        return str(found.experiment_id)
    location = artifacts.resolve().as_uri() if artifacts is not None else None
    return str(client.create_experiment(name, artifact_location=location))


def _mlflow_log_new(client: Any, run_id: str,
                    scalars: Mapping[int, Mapping[str, float]]) -> int:
    """Log the points whose (tag, step) the run lacks or holds with another value: a second
    call logs nothing. Returns the points logged."""
    from mlflow.entities import Metric

    by_tag: dict[str, dict[int, float]] = {}
    for step, values in scalars.items():
        for tag, value in _finite_values(values).items():
            by_tag.setdefault(tag, {})[int(step)] = value
    stamp = int(time.time() * 1000)
    metrics = []
    for tag, points in by_tag.items():
        latest: dict[int, tuple[int, float]] = {}
        for m in client.get_metric_history(run_id, tag):
            if m.step not in latest or m.timestamp >= latest[m.step][0]:
                latest[m.step] = (m.timestamp, m.value)
        metrics += [Metric(tag, value, stamp, step) for step, value in sorted(points.items())
                    if step not in latest or not math.isclose(latest[step][1], value,
                                                              rel_tol=1e-9, abs_tol=0.0)]
    for start in range(0, len(metrics), 1000):
        client.log_batch(run_id, metrics=metrics[start:start + 1000])
    return len(metrics)


def _mlflow_log_videos(client: Any, run_id: str, videos: Sequence[VideoFile]) -> None:
    for video in videos:  # the same artifact path again overwrites the file
        client.log_artifact(run_id, str(video.path), artifact_path=f"videos/{video.checkpoint}")


def write_mlflow(record: RunRecord, tracking_uri: str, artifacts: Path | None = None) -> str:
    """``record`` as an MLflow run in experiment ``<sweep>``, found again by its key: params and
    tags set once, metric points only where missing, videos as artifacts. Returns the run id."""
    from mlflow.entities import Param, RunTag

    client = mlflow_client(tracking_uri)
    experiment_id = _mlflow_experiment(client, record.sweep, artifacts)
    found = client.search_runs([experiment_id],
                               filter_string=f"tags.`{RUN_KEY_TAG}` = '{record.key}'",
                               max_results=1)
    tags = {**record.tags, RUN_KEY_TAG: record.key}
    if found:
        run_id = found[0].info.run_id
        have = dict(found[0].data.params)
    else:
        run_id = client.create_run(experiment_id, run_name=record.name, tags=tags).info.run_id
        have = {}
    params = [Param(str(k), str(v)[:6000]) for k, v in record.config.items()
              if str(k) not in have]
    for start in range(0, len(params), 100):  # MLflow takes at most 100 params a batch
        client.log_batch(run_id, params=params[start:start + 100])
    client.log_batch(run_id, tags=[RunTag(k, str(v)) for k, v in
                                   {**tags, **{f"summary.{k}": v
                                               for k, v in record.summary.items()}}.items()])
    _mlflow_log_new(client, run_id, record.scalars)
    _mlflow_log_videos(client, run_id, record.videos)
    client.set_terminated(run_id, status="FINISHED")
    return str(run_id)


# Weights & Biases ---------------------------------------------------------------------------
def wandb_run_id(sweep: str, policy_id: str) -> str:
    """The W&B run id of a policy of a sweep: the same on every call."""
    where = hashlib.sha256(f"{sweep}\0{policy_id}".encode()).hexdigest()[:8]
    return f"{policy_id[:16]}-{where}"


WandbMode = Literal["online", "offline", "disabled", "shared"]


def _wandb_mode() -> WandbMode:
    """``$WANDB_MODE`` when it names a mode W&B knows, else offline (never online by
    accident)."""
    mode = os.environ.get("WANDB_MODE") or "offline"
    return mode if mode in get_args(WandbMode) else "offline"  # type: ignore[return-value]


def _wandb_define_success(run: Any) -> None:
    run.define_metric(CHECKPOINT_STEP)
    for prefix in ("eval", "real"):
        for key in SUCCESS_KEYS:
            run.define_metric(f"{prefix}/{key}", step_metric=CHECKPOINT_STEP)


def _wandb_with_axis(values: Mapping[str, float], step: int) -> dict[str, Any]:
    logged: dict[str, Any] = _finite_values(values)
    if any(tag.rsplit("/", 1)[-1] in SUCCESS_KEYS for tag in logged):
        logged[CHECKPOINT_STEP] = step
    return logged


def write_wandb(record: RunRecord, out: Path, project: str | None = None) -> Path:
    """``record`` as W&B run ``record.key`` (group: the sweep) under ``<out>/wandb``: offline
    unless ``$WANDB_MODE`` says otherwise. Offline, an earlier folder of the same run id is
    removed first, so that ``wandb sync`` uploads the run once."""
    import shutil

    import wandb

    folder = Path(out)
    if _wandb_mode() == "offline":
        for old in (folder / "wandb").glob(f"offline-run-*-{record.key}"):
            shutil.rmtree(old)
    folder.mkdir(parents=True, exist_ok=True)
    run = wandb.init(
        project=project or os.environ.get("WANDB_PROJECT") or "cotrainctl",
        id=record.key, name=record.name, resume="allow", group=record.sweep,
        job_type=record.kind, config=dict(record.config),
        tags=[f"{k}={v}"[:64] for k, v in record.tags.items()],
        dir=str(folder), mode=_wandb_mode(),
        settings=wandb.Settings(console="off", x_disable_stats=True))
    try:
        _wandb_define_success(run)
        videos: dict[int, list[VideoFile]] = {}
        for video in record.videos:
            videos.setdefault(video.step, []).append(video)
        for step in sorted(set(record.scalars) | set(videos)):
            logged = _wandb_with_axis(record.scalars.get(step, {}), step)
            for video in videos.get(step, []):
                logged[video.key] = wandb.Video(str(video.path), format="gif")
            run.log(logged, step=int(step))
        for key, value in record.summary.items():
            run.summary[key] = value
        directory = Path(run.dir).parent
    finally:
        run.finish()
    return directory


def write_run(backend: str, record: RunRecord, out: Path, *,
              tracking_uri: str | None = None) -> str:
    """``record`` into ``backend`` (:func:`write_tensorboard`, :func:`write_mlflow`,
    :func:`write_wandb`); returns where it went."""
    if backend == "tensorboard":
        return str(write_tensorboard(record, out))
    if backend == "mlflow":
        uri = tracking_uri or f"sqlite:///{(Path(out) / 'mlflow.db').resolve()}"
        Path(out).mkdir(parents=True, exist_ok=True)
        return write_mlflow(record, uri, Path(out) / "artifacts")
    if backend == "wandb":
        return str(write_wandb(record, out))
    raise TrackerError(f"unknown tracker '{backend}'; known: {', '.join(sorted(BACKENDS))}")


# an evaluation's results into its policy's live run ---------------------------------------------
def log_evaluation(names: Sequence[str], policy_workdir: Path,
                   per_checkpoint: Mapping[str, Mapping[str, Any]], *,
                   videos: Sequence[VideoFile] = (), best_checkpoint: Any = None) -> list[str]:
    """Success ± SE per checkpoint (and the trial videos) into the runs that the policy's
    training opened in its work folder ``policy_workdir``, one per tracker of ``names``.

    TensorBoard: an extra event file in the training's run folder (replaced when the
    evaluation runs again); MLflow: the run named by ``mlruns/run_id`` (points it already has
    are not logged again; videos as artifacts); W&B: the training's run id resumed (offline, a
    new folder of that id, which ``wandb sync`` uploads after the training's). A tracker whose
    run is not there (the training ran without it, or its work folder was deleted) is left
    out: ``cotrainctl sync`` writes the whole run from the store. Returns the trackers logged.
    """
    scalars = success_scalars(per_checkpoint)
    if not scalars:
        return []
    done = []
    for name in check_trackers(names):
        if name == "tensorboard":
            runs = [p for p in (Path(policy_workdir) / "tb").glob("*") if p.is_dir()]
            if len(runs) == 1:
                texts = {"videos": "\n".join(f"- step {v.step}, trial {v.trial}: `{v.path}`"
                                             for v in videos)} if videos else None
                _write_events(runs[0], scalars, suffix=EVAL_SUFFIX, texts=texts)
                done.append(name)
        elif name == "mlflow":
            folder = Path(policy_workdir) / BACKENDS["mlflow"].folder
            id_file = folder / "run_id"
            if id_file.is_file():
                uri = os.environ.get("MLFLOW_TRACKING_URI") or \
                    f"sqlite:///{(folder / 'mlflow.db').resolve()}"
                client = mlflow_client(uri)
                run_id = id_file.read_text().strip()
                try:
                    client.get_run(run_id)
                except Exception:  # not in this tracking store
                    continue
                _mlflow_log_new(client, run_id, scalars)
                _mlflow_log_videos(client, run_id, videos)
                if best_checkpoint is not None:
                    client.set_tag(run_id, "summary.best_checkpoint", str(best_checkpoint))
                done.append(name)
        elif name == "wandb" and _wandb_log_evaluation(Path(policy_workdir), scalars, videos,
                                                       best_checkpoint):
            done.append(name)
    return done


def _wandb_log_evaluation(workdir: Path, scalars: Mapping[int, Mapping[str, float]],
                          videos: Sequence[VideoFile], best_checkpoint: Any) -> bool:
    runs = sorted((workdir / "wandb").glob("*run-*-*"))
    ids = {p.name.split("-", 3)[3] for p in runs if p.is_dir() and p.name.count("-") >= 3}
    if len(ids) != 1:
        return False
    import wandb

    # a run folder is named by its start second: never that of the training's own folder
    while any(p.name.split("-")[2] == time.strftime("%Y%m%d_%H%M%S") for p in runs):
        time.sleep(0.1)
    run = wandb.init(project=os.environ.get("WANDB_PROJECT") or "cotrainctl", id=ids.pop(),
                     resume="allow", group=os.environ.get(SWEEP_ENV) or None,
                     dir=str(workdir), mode=_wandb_mode(),
                     settings=wandb.Settings(console="off", x_disable_stats=True))
    try:
        _wandb_define_success(run)
        by_step: dict[int, list[VideoFile]] = {}
        for video in videos:
            by_step.setdefault(video.step, []).append(video)
        for step in sorted(scalars):
            logged = _wandb_with_axis(scalars[step], step)
            for video in by_step.get(step, []):
                logged[video.key] = wandb.Video(str(video.path), format="gif")
            run.log(logged)
        if best_checkpoint is not None:
            run.summary["eval/best_checkpoint"] = best_checkpoint
    finally:
        run.finish()
    return True


__all__ = ["BACKENDS", "NONE", "SWEEP_ENV", "TRACKERS_ENV", "BackendInfo", "MlflowTracker",
           "RunRecord", "TensorBoardTracker", "Tracker", "TrackerError", "Trackers", "VideoFile",
           "WandbTracker", "check_trackers", "eval_videos", "log_evaluation", "missing_packages",
           "open_trackers", "parse_trackers", "resolve_trackers", "run_slug", "success_scalars",
           "trackers_from_env", "wandb_run_id", "write_mlflow", "write_run", "write_tensorboard",
           "write_wandb"]
