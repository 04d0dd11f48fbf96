"""Read-only views of the store for the dashboard's pages (:mod:`cotrainctl.dashboard`),
built from aggregate queries.

Every function takes a read-only session and runs a fixed, small number of statements
whatever the sweep's size (``GROUP BY`` counts, one join per table): a sweep of thousands of
policies renders in well under a second. The dataclasses are plain values the templates and
the JSON endpoints read.
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections import defaultdict
from collections.abc import Collection
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from sqlalchemy import Integer, case, func, or_, select
from sqlalchemy.orm import Session
from sqlalchemy.sql import Select

from cotrainctl.analysis.stats import smoothed_rate, weighting_se
from cotrainctl.roles import TRAIN_ROLE, evaluation_role
from cotrainctl.settings.coords import CellCoords
from cotrainctl.store.db import StoreLayout
from cotrainctl.store.models import (
    AttemptModel,
    CellModel,
    CellTaskModel,
    EdgeModel,
    MetricModel,
    SweepModel,
    SweepTaskModel,
    TaskModel,
    TaskState,
    TrialModel,
    table,
)
from cotrainctl.store.queries import running_task
from cotrainctl.store.results import REAL_EVAL_KIND, policy_roles
from cotrainctl.workdir import read_manifest

#: files of an eval task's manifest shown as videos
VIDEO_SUFFIXES = (".gif", ".mp4", ".webm")
#: failed tasks listed per sweep, and log bytes read per failure
FAILURES_SHOWN = 10
LOG_TAIL_BYTES = 4000
TRIALS_SHOWN = 500
VIDEOS_SHOWN = 24
TASK_ID = re.compile(r"^[0-9a-f]{6,64}$")
#: a success figure from fewer trials than this is marked "low n" on every page
LOW_N_TRIALS = 20

tasks_t, links_t = table(TaskModel), table(SweepTaskModel)
attempts_t, cells_t, cell_tasks_t = table(AttemptModel), table(CellModel), table(CellTaskModel)
trials_t, metrics_t, edges_t = table(TrialModel), table(MetricModel), table(EdgeModel)


# -- success figures ----------------------------------------------------------------------------
def percent(value: float) -> str:
    """``0.375`` → ``37.5%``; one decimal, two below 1 % (a small SE is not shown as 0)."""
    return f"{100 * value:.2f}%" if 0 < abs(value) < 0.01 else f"{100 * value:.1f}%"


@dataclass(frozen=True)
class Rate:
    """A success figure as every page shows it: s/n, the observed rate, and its SE.

    The SE is the report's smoothed one (:func:`cotrainctl.analysis.stats.weighting_se`:
    sqrt(p̃(1 − p̃)/n) with p̃ = (s + 1)/(n + 2), what the report's separation rule uses), so
    0/2 is not shown as an exact 0 %; p̃ itself (:func:`~cotrainctl.analysis.stats.smoothed_rate`)
    is given beside the observed rate s/n. Figures from fewer than :data:`LOW_N_TRIALS` trials
    are ``low_n``.
    """

    successes: int
    n_trials: int

    @property
    def rate(self) -> float | None:
        """The observed rate s/n (None without trials)."""
        return self.successes / self.n_trials if self.n_trials else None

    @property
    def smoothed(self) -> float | None:
        """p̃ = (s + 1)/(n + 2) (None without trials)."""
        return smoothed_rate(self.successes, self.n_trials) if self.n_trials else None

    @property
    def se(self) -> float | None:
        """sqrt(p̃(1 − p̃)/n), never 0 (None without trials)."""
        return weighting_se(self.successes, self.n_trials) if self.n_trials else None

    @property
    def low_n(self) -> bool:
        return 0 < self.n_trials < LOW_N_TRIALS

    @property
    def counts(self) -> str:
        """``3/8``."""
        return f"{self.successes}/{self.n_trials}"

    @property
    def short(self) -> str:
        """What a tile shows on its second line: ``3/8 ±17`` (the SE in percentage points)."""
        if self.se is None:
            return ""
        points = 100 * self.se
        return f"{self.counts} ±{points:.0f}" if points >= 1 else f"{self.counts} ±{points:.1f}"

    @property
    def text(self) -> str:
        """``3/8 = 37.5% ± 17.3% (p̃ = 40.0%)``, with ``, low n`` under :data:`LOW_N_TRIALS`."""
        if self.rate is None or self.se is None or self.smoothed is None:
            return "no trials"
        return (f"{self.counts} = {percent(self.rate)} ± {percent(self.se)} "
                f"(p̃ = {percent(self.smoothed)}{', low n' if self.low_n else ''})")

    def to_json(self) -> dict[str, Any]:
        return {"successes": self.successes, "n_trials": self.n_trials, "rate": self.rate,
                "smoothed_rate": self.smoothed, "se": self.se, "low_n": self.low_n}


class TrialCounts:
    """What a tile and a checkpoint row share: ``successes`` of ``n_trials``, as a
    :class:`Rate`."""

    successes: int
    n_trials: int

    @property
    def rate(self) -> Rate:
        return Rate(self.successes, self.n_trials)

    @property
    def success_rate(self) -> float | None:
        """The observed rate s/n."""
        return self.rate.rate


# -- the sweeps page ----------------------------------------------------------------------------
@dataclass
class Failure:
    """A failed task and the end of its log."""

    id: str
    kind: str
    label: str
    attempts: int
    log_tail: str


@dataclass
class Eta:
    """Time left, from measured task times.

    ``seconds`` = Σ over kinds (mean duration of the kind's succeeded attempts × its remaining
    tasks) / ``parallelism``, where parallelism is the larger of the tasks running now and
    the mean concurrency the sweep's finished attempts showed. Kinds with remaining tasks but
    no finished attempt yet are listed in ``unknown`` (their time is not in ``seconds``).
    """

    seconds: float | None
    parallelism: float
    mean_s: dict[str, float]
    unknown: list[str]
    remaining: int = 0  # tasks not done yet (pending, ready, running, interrupted)


@dataclass
class SweepSummary:
    """One sweep's line on the overview: counts by kind and state, progress, ETA, failures."""

    id: int
    name: str
    description: str
    tags: list[str]
    note: str
    updated_at: float
    counts: dict[str, dict[str, int]]
    eta: Eta
    failures: list[Failure] = field(default_factory=list)

    @property
    def totals(self) -> dict[str, int]:
        result: dict[str, int] = defaultdict(int)
        for states in self.counts.values():
            for state, n in states.items():
                result[state] += n
        return dict(result)

    @property
    def n_tasks(self) -> int:
        return sum(self.totals.values())

    @property
    def done(self) -> int:
        return sum(n for s, n in self.totals.items() if s in TaskState.DONE)

    @property
    def progress(self) -> float:
        return self.done / self.n_tasks if self.n_tasks else 0.0

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "totals": self.totals, "n_tasks": self.n_tasks,
                "done": self.done, "progress": self.progress}


@lru_cache(maxsize=512)
def recipe_description(recipe_text: str) -> str:
    """The recipe's ``description:`` (empty when absent or when the text does not parse)."""
    import yaml

    try:
        data = yaml.safe_load(recipe_text) if recipe_text else None
    except yaml.YAMLError:
        return ""
    value = data.get("description") if isinstance(data, dict) else None
    return str(value) if value is not None else ""


def _counts(session: Session, sweep_id: int | None = None) -> dict[int, dict[str, dict[str, int]]]:
    """sweep id → kind → state → tasks, in one GROUP BY."""
    query = (select(links_t.c.sweep_id, tasks_t.c.kind, tasks_t.c.state, func.count())
             .select_from(links_t.join(tasks_t, links_t.c.task_id == tasks_t.c.id))
             .group_by(links_t.c.sweep_id, tasks_t.c.kind, tasks_t.c.state))
    if sweep_id is not None:
        query = query.where(links_t.c.sweep_id == sweep_id)
    counts: dict[int, dict[str, dict[str, int]]] = defaultdict(lambda: defaultdict(dict))
    for sid, kind, state, n in session.execute(query):
        counts[sid][kind][state] = int(n)
    return counts


def _timings(session: Session, sweep_id: int | None = None) -> dict[int, dict[str, Any]]:
    """Per sweep: kind → (mean s, n) of succeeded attempts, and the finished attempts' span."""
    duration = attempts_t.c.ended_at - attempts_t.c.started_at
    query = (select(links_t.c.sweep_id, tasks_t.c.kind, func.avg(duration), func.count(),
                    func.sum(duration), func.min(attempts_t.c.started_at),
                    func.max(attempts_t.c.ended_at))
             .select_from(attempts_t.join(tasks_t, tasks_t.c.id == attempts_t.c.task_id)
                          .join(links_t, links_t.c.task_id == tasks_t.c.id))
             .where(attempts_t.c.state == TaskState.SUCCEEDED, attempts_t.c.ended_at.is_not(None))
             .group_by(links_t.c.sweep_id, tasks_t.c.kind))
    if sweep_id is not None:
        query = query.where(links_t.c.sweep_id == sweep_id)
    result: dict[int, dict[str, Any]] = defaultdict(lambda: {"mean": {}, "busy": 0.0,
                                                             "start": math.inf, "end": -math.inf})
    for sid, kind, mean, _n, busy, start, end in session.execute(query):
        entry = result[sid]
        entry["mean"][kind] = float(mean)
        entry["busy"] += float(busy or 0.0)
        entry["start"] = min(entry["start"], float(start))
        entry["end"] = max(entry["end"], float(end))
    return result


def estimate_eta(counts: dict[str, dict[str, int]], timing: dict[str, Any] | None) -> Eta:
    """The ETA of one sweep from its counts and measured attempt times (see :class:`Eta`)."""
    timing = timing or {"mean": {}, "busy": 0.0, "start": math.inf, "end": -math.inf}
    running = sum(states.get(TaskState.RUNNING, 0) for states in counts.values())
    span = timing["end"] - timing["start"]
    observed = timing["busy"] / span if span > 0 else 1.0
    parallelism = max(1.0, float(running), observed)
    work, unknown, left = 0.0, [], 0
    timed = False
    for kind, states in sorted(counts.items()):
        remaining = sum(n for s, n in states.items() if s not in TaskState.DONE)
        if not remaining:
            continue
        left += remaining
        if kind not in timing["mean"]:
            unknown.append(kind)
            continue
        timed = True
        work += timing["mean"][kind] * remaining
    seconds = 0.0 if not left else (work / parallelism if timed else None)
    return Eta(seconds, parallelism, dict(timing["mean"]), unknown, left)


def read_log_tail(path: str, max_bytes: int = LOG_TAIL_BYTES) -> str:
    """The last ``max_bytes`` of a log file the store names ("" when it is gone)."""
    if not path:
        return ""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            fh.seek(max(0, size - max_bytes))
            return fh.read().decode(errors="replace")
    except OSError:
        return ""


def _failures(session: Session, sweep_ids: list[int]) -> dict[int, list[Failure]]:
    """The latest failed tasks of each sweep with their log tails (the task's recorded error,
    else its last attempt's tail, else the end of that attempt's log file).

    One query per sweep, driven by the task-state index (failed tasks are few).
    """
    result: dict[int, list[Failure]] = defaultdict(list)
    for sweep_id in sweep_ids:
        rows = list(session.execute(
            select(tasks_t.c.id, tasks_t.c.kind, tasks_t.c.label, tasks_t.c.attempts,
                   tasks_t.c.error)
            .where(tasks_t.c.state == TaskState.FAILED,
                   select(links_t.c.task_id).where(links_t.c.sweep_id == sweep_id,
                                                   links_t.c.task_id == tasks_t.c.id).exists())
            .order_by(tasks_t.c.updated_at.desc()).limit(FAILURES_SHOWN)))
        tails: dict[str, tuple[str | None, str]] = {}
        if rows:
            for task_id, tail, log_path in session.execute(
                    select(attempts_t.c.task_id, attempts_t.c.log_tail, attempts_t.c.log_path)
                    .where(attempts_t.c.task_id.in_([r.id for r in rows]))
                    .order_by(attempts_t.c.number)):
                tails[task_id] = (tail, log_path or "")  # the last attempt's wins
        for task_id, kind, label, attempts, error in rows:
            tail, log_path = tails.get(task_id, (None, ""))
            text = error or tail or read_log_tail(log_path)
            result[sweep_id].append(Failure(task_id, kind, label or "", int(attempts or 0),
                                            (text or "(no log)")[-LOG_TAIL_BYTES:]))
    return result


class TimingCache:
    """Measured attempt times (:func:`_timings`), re-read at most every ``ttl_s`` seconds.

    They aggregate every finished attempt of a sweep, the most expensive query of the pages,
    and move slowly; counts and states are always read afresh.
    """

    def __init__(self, ttl_s: float = 10.0) -> None:
        self.ttl_s = ttl_s
        self._entries: dict[int | None, tuple[float, dict[int, dict[str, Any]]]] = {}
        self._lock = threading.Lock()

    def get(self, session: Session, sweep_id: int | None) -> dict[int, dict[str, Any]]:
        now = time.monotonic()
        with self._lock:
            entry = self._entries.get(sweep_id)
        if entry is not None and now - entry[0] < self.ttl_s:
            return entry[1]
        value = _timings(session, sweep_id)
        with self._lock:
            self._entries[sweep_id] = (now, value)
        return value


def sweep_summaries(session: Session, name: str | None = None,
                    timings: TimingCache | None = None) -> list[SweepSummary]:
    """Every sweep (or the one named), newest first, with counts, ETA and failures."""
    query = select(SweepModel.id, SweepModel.name, SweepModel.recipe_text, SweepModel.tags,
                   SweepModel.note, SweepModel.updated_at).order_by(SweepModel.updated_at.desc())
    if name is not None:
        query = query.where(SweepModel.name == name)
    sweeps = list(session.execute(query))
    one = sweeps[0].id if name is not None and sweeps else None
    counts = _counts(session, one)
    measured = timings.get(session, one) if timings is not None else _timings(session, one)
    failures = _failures(session, [s.id for s in sweeps]) if sweeps else {}
    return [SweepSummary(id=s.id, name=s.name, description=recipe_description(s.recipe_text or ""),
                         tags=list(s.tags or []), note=s.note or "", updated_at=s.updated_at,
                         counts={k: dict(v) for k, v in counts.get(s.id, {}).items()},
                         eta=estimate_eta(counts.get(s.id, {}), measured.get(s.id)),
                         failures=failures.get(s.id, []))
            for s in sweeps]


# -- a sweep's cell grid ------------------------------------------------------------------------
@dataclass
class Tile(TrialCounts):
    """One policy of a cell: where it stands and how well it does so far."""

    cell: int
    role: str
    policy_id: str | None
    eval_id: str | None
    state: str
    n_trials: int = 0
    successes: int = 0
    checkpoint: str | None = None

    def to_json(self) -> dict[str, Any]:
        rate = self.rate
        return {"cell": self.cell, "role": self.role, "policy_id": self.policy_id,
                "eval_id": self.eval_id, "state": self.state, "n_trials": self.n_trials,
                "successes": self.successes, "checkpoint": self.checkpoint,
                "success_rate": self.success_rate, "smoothed_rate": rate.smoothed,
                "success_se": rate.se, "low_n": rate.low_n, "detail": rate.short,
                "stats": rate.text}


@dataclass
class GridRow:
    """Cells sharing |D_T|, |D_S| and the non-α axes; one column per α label."""

    label: str
    columns: dict[str, list[int]]  # α label → cell indices


@dataclass
class Grid:
    """A sweep's cells laid out by (|D_T| × |D_S| × other axes) rows and α columns."""

    alphas: list[str]
    rows: list[GridRow]
    #: cell index → its coordinates (None for a cell that trains no policy)
    cells: dict[int, CellCoords | None]
    tiles: dict[int, list[Tile]]  # cell index → its policies (train, finetune)

    def to_json(self) -> dict[str, Any]:
        return {"alphas": self.alphas,
                "rows": [{"label": r.label, "columns": r.columns} for r in self.rows],
                "tiles": [t.to_json() for ts in self.tiles.values() for t in ts]}


def combined_state(states: list[str]) -> str:
    """A policy's state from its training's and evaluation's.

    Failed, running, interrupted or cancelled work wins (in that order); a policy whose
    training succeeded but whose evaluation waits is ``ready``; all succeeded is succeeded.
    """
    present = set(states)
    if not present:
        return TaskState.PENDING
    if present == {TaskState.SUCCEEDED}:
        return TaskState.SUCCEEDED
    for state in (TaskState.FAILED, TaskState.RUNNING, TaskState.INTERRUPTED,
                  TaskState.CANCELLED):
        if state in present:
            return state
    if present & {TaskState.SUCCEEDED, TaskState.READY}:
        return TaskState.READY
    return TaskState.PENDING


def _alpha_text(coords: CellCoords | None) -> str:
    return "-" if coords is None else coords.alpha_text


def row_label(coords: CellCoords | None) -> str:
    """|D_T|, |D_S| and every other axis the sweep varies except α."""
    if coords is None:
        return "|D_T|=- |D_S|=-"
    parts = [f"|D_T|={coords.target_demos}", f"|D_S|={coords.sim_demos}"]
    for key, value in sorted(coords.axes.items()):
        if "alpha" in key or key.endswith(("demos", ".demos")):
            continue
        parts.append(f"{key.rsplit('.', 1)[-1]}={value}")
    return " ".join(parts)


def checkpoint_counts(session: Session, eval_ids: Select[Any] | list[str]
                      ) -> dict[str, dict[str, tuple[int, int]]]:
    """eval task id → checkpoint → (trials, successes), in one GROUP BY."""
    per_checkpoint: dict[str, dict[str, tuple[int, int]]] = defaultdict(dict)
    for task_id, checkpoint, n, wins in session.execute(
            select(trials_t.c.task_id, trials_t.c.checkpoint, func.count(),
                   func.sum(case((trials_t.c.success, 1), else_=0)).cast(Integer))
            .where(trials_t.c.task_id.in_(eval_ids))
            .group_by(trials_t.c.task_id, trials_t.c.checkpoint)):
        per_checkpoint[task_id][checkpoint] = (int(n), int(wins or 0))
    return per_checkpoint


@dataclass(frozen=True)
class KindOutputs:
    """The task kinds the pages tell apart: those that produce policies, and those that
    produce analyses (which read a policy through their ``policy`` input, as evaluations do).
    The dashboard reads them from the task registry (``TaskKind.produces``)."""

    policies: frozenset[str]
    analyses: frozenset[str]



def sweep_grid(session: Session, sweep_id: int, outputs: KindOutputs) -> Grid:
    """The cell grid of one sweep, with each policy's state and success so far (3 queries):
    a tile per policy of a cell (:func:`cotrainctl.store.results.policy_roles`)."""
    cells = {int(index): CellCoords.from_json(coords) if coords else None
             for index, coords in session.execute(
        select(cells_t.c.index, cells_t.c.coords).where(cells_t.c.sweep_id == sweep_id)
        .order_by(cells_t.c.index))}
    sweep_cells = select(cells_t.c.id).where(cells_t.c.sweep_id == sweep_id)
    rows = session.execute(
        select(cells_t.c.index, cell_tasks_t.c.role, tasks_t.c.id, tasks_t.c.kind,
               tasks_t.c.state, tasks_t.c.summary["best_checkpoint"].as_string())
        .select_from(cell_tasks_t.join(cells_t, cells_t.c.id == cell_tasks_t.c.cell_id)
                     .join(tasks_t, tasks_t.c.id == cell_tasks_t.c.task_id))
        .where(cell_tasks_t.c.cell_id.in_(sweep_cells)))
    roles: dict[int, dict[str, tuple[str, str, str | None]]] = defaultdict(dict)
    kinds: dict[int, dict[str, str]] = defaultdict(dict)
    for index, role, task_id, kind, state, best in rows:
        roles[int(index)][role] = (task_id, state, best)
        kinds[int(index)][role] = kind
    eval_ids = select(cell_tasks_t.c.task_id).where(  # the roles evaluation_role gives
        cell_tasks_t.c.cell_id.in_(sweep_cells),
        or_(cell_tasks_t.c.role == evaluation_role(TRAIN_ROLE),
            cell_tasks_t.c.role.startswith(evaluation_role(""), autoescape=True)))
    per_checkpoint = checkpoint_counts(session, eval_ids)
    tiles: dict[int, list[Tile]] = {}
    for index in cells:
        cell_roles = roles.get(index, {})
        tiles[index] = []
        for policy_role in policy_roles(kinds.get(index, {}), outputs.policies):
            policy_id, policy_state, _ = cell_roles[policy_role]
            eval_id, eval_state, best = cell_roles.get(evaluation_role(policy_role),
                                                       (None, None, None))
            tile = Tile(index, policy_role, policy_id, eval_id,
                        combined_state([policy_state] + ([eval_state] if eval_state else [])))
            checkpoints = per_checkpoint.get(eval_id or "", {})
            if checkpoints:
                chosen = best if best in checkpoints else max(
                    checkpoints, key=lambda c: (checkpoints[c][1] / checkpoints[c][0],
                                                checkpoints[c][0]))
                tile.checkpoint = chosen
                tile.n_trials, tile.successes = checkpoints[chosen]
            tiles[index].append(tile)
    alphas: list[str] = []
    grid_rows: dict[str, GridRow] = {}
    for index, coords in cells.items():
        alpha, label = _alpha_text(coords), row_label(coords)
        if alpha not in alphas:
            alphas.append(alpha)
        grid_rows.setdefault(label, GridRow(label, {})).columns.setdefault(alpha, []).append(index)
    return Grid(alphas, list(grid_rows.values()), cells, tiles)


# -- comparing policies and cells ---------------------------------------------------------------
#: what the overlay view can draw: metric name → axis label ("success": rate per checkpoint)
OVERLAY_METRICS = {"train_loss": "training loss", "test_loss": "test loss",
                   "action_mse": "offline action MSE", "success": "success rate"}
#: curves drawn at most in one overlay (the first ones selected, in grid order)
MAX_OVERLAY = 40
#: the offline metrics the parallel-coordinates view shows per cell
PARALLEL_METRICS = ("action_mse", "test_loss")


def policy_label(coords: CellCoords | None, role: str) -> str:
    """A short name of a cell's policy: α, then its grid row's label (|D_T|, |D_S| and the
    other axes the sweep varies), e.g. ``α=0.5 |D_T|=10 |D_S|=100 seed=1``; ``(finetune)``
    for a finetuned policy."""
    return (f"α={_alpha_text(coords)} {row_label(coords)}"
            + (f" ({role})" if role != "train" else ""))


def select_tiles(grid: Grid, policies: list[str], cells: list[int]) -> list[Tile]:
    """The tiles (policies) of the grid whose policy id is one of ``policies`` (full ids or
    prefixes of at least 6 hex digits) or whose cell is one of ``cells``, in grid order."""
    refs = [ref for ref in policies if TASK_ID.match(ref)]
    wanted = set(cells)
    chosen = []
    for index in grid.cells:
        for tile in grid.tiles.get(index, []):
            if tile.policy_id is None:
                continue
            if index in wanted or any(tile.policy_id.startswith(ref) for ref in refs):
                chosen.append(tile)
    return chosen


def policy_metrics(session: Session, task_ids: Select[Any] | list[str], names: list[str]
                   ) -> dict[str, dict[str, list[tuple[int, float]]]]:
    """task id → metric name → (step, value) by step, for some tasks and metrics (1 query)."""
    result: dict[str, dict[str, list[tuple[int, float]]]] = defaultdict(lambda: defaultdict(list))
    for task_id, name, step, value in session.execute(
            select(metrics_t.c.task_id, metrics_t.c.name, metrics_t.c.step, metrics_t.c.value)
            .where(metrics_t.c.task_id.in_(task_ids), metrics_t.c.name.in_(names))
            .order_by(metrics_t.c.task_id, metrics_t.c.name, metrics_t.c.step)):
        result[task_id][name].append((int(step), float(value)))
    return {task: dict(series) for task, series in result.items()}


@dataclass
class OverlayCurve:
    """One policy's curve in the overlay view; ``rates`` only for the success metric."""

    tile: Tile
    label: str
    points: list[tuple[int, float]]
    rates: list[Rate] = field(default_factory=list)


def overlay_curves(session: Session, grid: Grid, tiles: list[Tile], metric: str
                   ) -> list[OverlayCurve]:
    """The curve of ``metric`` of each tile's policy (2 queries at most, whatever the count).

    Loss metrics are the training task's series; ``success`` is the observed rate at each
    checkpoint its evaluation ran (``latest``: the policy's last recorded step).
    """
    ids = [t.policy_id for t in tiles if t.policy_id]
    if metric == "success":
        series = policy_metrics(session, ids, [m for m in OVERLAY_METRICS if m != "success"])
        counts = checkpoint_counts(session, [t.eval_id for t in tiles if t.eval_id])
    else:
        series = policy_metrics(session, ids, [metric])
        counts = {}
    curves = []
    for tile in tiles:
        label = policy_label(grid.cells.get(tile.cell), tile.role)
        own = series.get(tile.policy_id or "", {})
        if metric != "success":
            curves.append(OverlayCurve(tile, label, list(own.get(metric, []))))
            continue
        last = max((step for points in own.values() for step, _ in points), default=None)
        rows = []
        for checkpoint, (n, wins) in counts.get(tile.eval_id or "", {}).items():
            step = _checkpoint_step(checkpoint, last)
            if step is not None and n:
                rows.append((step, Rate(wins, n)))
        rows.sort(key=lambda r: r[0])
        curves.append(OverlayCurve(tile, label, [(s, r.rate or 0.0) for s, r in rows],
                                   [r for _, r in rows]))
    return curves


@dataclass
class CellFigures:
    """One cell in the parallel-coordinates view: its coordinates, its policy's success at the
    tile's checkpoint and its offline metrics at that checkpoint's step (the last recorded
    values while no checkpoint is evaluated)."""

    cell: int
    coords: CellCoords | None
    tile: Tile
    label: str
    metrics: dict[str, float | None]
    step: int | None

    def to_json(self) -> dict[str, Any]:
        coords = self.coords
        return {"cell": self.cell, "label": self.label, "policy_id": self.tile.policy_id,
                "target_demos": coords.target_demos if coords else None,
                "sim_demos": coords.sim_demos if coords else None,
                "alpha": coords.alpha if coords else None,
                "alpha_label": _alpha_text(coords), "seed": coords.seed if coords else None,
                "strategy": coords.strategy if coords else None,
                "checkpoint": self.tile.checkpoint, "step": self.step,
                **self.tile.rate.to_json(), **self.metrics}


def _at_step(points: list[tuple[int, float]], step: int | None) -> float | None:
    """The value at ``step`` (None when it was not recorded there); the last value when
    ``step`` is None (no evaluated checkpoint yet)."""
    if step is None:
        return points[-1][1] if points else None
    return next((value for at, value in points if at == step), None)


def parallel_cells(session: Session, sweep_id: int, grid: Grid, role: str = "train"
                   ) -> list[CellFigures]:
    """Every cell with a ``role`` policy (``train`` or ``finetune``), for parallel coordinates
    (1 query besides the grid's)."""
    sweep_cells = select(cells_t.c.id).where(cells_t.c.sweep_id == sweep_id)
    policy_ids = select(cell_tasks_t.c.task_id).where(cell_tasks_t.c.cell_id.in_(sweep_cells),
                                                      cell_tasks_t.c.role == role)
    series = policy_metrics(session, policy_ids, list(PARALLEL_METRICS))
    result = []
    for index, coords in grid.cells.items():
        tile = next((t for t in grid.tiles.get(index, []) if t.role == role), None)
        if tile is None or tile.policy_id is None:
            continue
        own = series.get(tile.policy_id, {})
        last = max((step for points in own.values() for step, _ in points), default=None)
        step = _checkpoint_step(tile.checkpoint, last) if tile.checkpoint else None
        result.append(CellFigures(index, coords, tile, policy_label(coords, role),
                                  {m: _at_step(own.get(m, []), step) for m in PARALLEL_METRICS},
                                  step if step is not None else last))
    return result


def find_sweep_id(session: Session, name: str) -> int | None:
    return session.scalar(select(SweepModel.id).where(SweepModel.name == name))


# -- a policy's page ----------------------------------------------------------------------------
@dataclass
class CheckpointRow(TrialCounts):
    """One evaluated checkpoint of a policy: offline action MSE and success with SE."""

    eval_id: str
    checkpoint: str
    step: int | None
    n_trials: int
    successes: int
    action_mse: float | None
    action_mse_se: float | None
    test_loss: float | None
    real: bool

    @property
    def smoothed_rate(self) -> float | None:
        """p̃ = (s + 1)/(n + 2)."""
        return self.rate.smoothed

    @property
    def success_se(self) -> float | None:
        """The report's smoothed SE sqrt(p̃(1 − p̃)/n) (see :class:`Rate`)."""
        return self.rate.se

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "success_rate": self.success_rate,
                "smoothed_rate": self.smoothed_rate, "success_se": self.success_se,
                "low_n": self.rate.low_n}


@dataclass
class EvalInfo:
    id: str
    kind: str
    state: str
    label: str
    videos: list[str] = field(default_factory=list)


@dataclass
class PolicyView:
    """Everything the policy page shows."""

    id: str
    kind: str
    label: str
    state: str
    params: dict[str, Any]
    sweeps: list[str]
    series: dict[str, list[tuple[int, float]]]  # metric name → (step, value) by step
    checkpoints: list[CheckpointRow]
    evals: list[EvalInfo]
    trials: list[dict[str, Any]]
    running: dict[str, Any] | None
    updated_at: float

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "label": self.label, "state": self.state,
                "sweeps": self.sweeps, "series": self.series,
                "checkpoints": [c.to_json() for c in self.checkpoints],
                "evals": [asdict(e) for e in self.evals], "n_trials": len(self.trials),
                "running": self.running, "updated_at": self.updated_at}


def _metric_series(session: Session, task_id: str) -> dict[str, list[tuple[int, float]]]:
    series: dict[str, list[tuple[int, float]]] = defaultdict(list)
    for name, step, value in session.execute(
            select(metrics_t.c.name, metrics_t.c.step, metrics_t.c.value)
            .where(metrics_t.c.task_id == task_id).order_by(metrics_t.c.name, metrics_t.c.step)):
        series[name].append((int(step), float(value)))
    return dict(series)


def _checkpoint_step(checkpoint: str, last_step: int | None) -> int | None:
    if checkpoint.isdigit():
        return int(checkpoint)
    return last_step if checkpoint == "latest" else None


def resolve_task_id(session: Session, ref: str) -> str | None:
    """The full id of a task given its id or a unique prefix (≥ 6 hex digits); else None."""
    if not TASK_ID.match(ref):
        return None
    if len(ref) == 64:
        return ref if session.scalar(select(tasks_t.c.id).where(tasks_t.c.id == ref)) else None
    found = list(session.scalars(select(tasks_t.c.id).where(tasks_t.c.id.startswith(ref))
                                 .limit(2)))
    return found[0] if len(found) == 1 else None


def policy_view(session: Session, layout: StoreLayout, task_id: str,
                analysis_kinds: Collection[str]) -> PolicyView | None:
    """A policy (or any task)'s metrics, evaluations (the tasks that read it as their
    ``policy`` input, those of ``analysis_kinds`` aside), trials and videos; None when
    unknown."""
    task = session.execute(select(tasks_t.c.id, tasks_t.c.kind, tasks_t.c.label, tasks_t.c.state,
                                  tasks_t.c.params, tasks_t.c.updated_at)
                           .where(tasks_t.c.id == task_id)).first()
    if task is None:
        return None
    sweeps = list(session.scalars(
        select(SweepModel.name).join(links_t, links_t.c.sweep_id == SweepModel.id)
        .where(links_t.c.task_id == task_id).order_by(SweepModel.name)))
    series = _metric_series(session, task_id)
    last_step = max((s for points in series.values() for s, _ in points), default=None)
    evals = [EvalInfo(r.id, r.kind, r.state, r.label or "") for r in session.execute(
        select(tasks_t.c.id, tasks_t.c.kind, tasks_t.c.state, tasks_t.c.label)
        .join(edges_t, edges_t.c.task_id == tasks_t.c.id)
        .where(edges_t.c.input_id == task_id, edges_t.c.role == "policy",
               tasks_t.c.kind.notin_(analysis_kinds))
        .order_by(tasks_t.c.kind, tasks_t.c.id))]
    eval_ids = [e.id for e in evals]
    # a task without a separate evaluation (an eval task itself, a test kind) shows its own trials
    trial_owners = eval_ids or [task_id]
    kinds = {e.id: e.kind for e in evals}
    at_step = {name: dict(points) for name, points in series.items()}
    checkpoints = []
    for owner, checkpoint, n, wins in session.execute(
            select(trials_t.c.task_id, trials_t.c.checkpoint, func.count(),
                   func.sum(case((trials_t.c.success, 1), else_=0)).cast(Integer))
            .where(trials_t.c.task_id.in_(trial_owners))
            .group_by(trials_t.c.task_id, trials_t.c.checkpoint)
            .order_by(trials_t.c.task_id, trials_t.c.checkpoint)):
        step = _checkpoint_step(checkpoint, last_step)
        checkpoints.append(CheckpointRow(
            owner, checkpoint, step, int(n), int(wins or 0),
            at_step.get("action_mse", {}).get(step) if step is not None else None,
            at_step.get("action_mse_se", {}).get(step) if step is not None else None,
            at_step.get("test_loss", {}).get(step) if step is not None else None,
            kinds.get(owner) == REAL_EVAL_KIND))
    checkpoints.sort(key=lambda c: (c.eval_id, c.step if c.step is not None else -1))
    trials = [dict(r._mapping) for r in session.execute(
        select(trials_t.c.task_id, trials_t.c.checkpoint, trials_t.c.trial, trials_t.c.success,
               trials_t.c.failure_reason, trials_t.c.position_error_m,
               trials_t.c.angle_error_rad, trials_t.c.duration_s, trials_t.c.real)
        .where(trials_t.c.task_id.in_(trial_owners))
        .order_by(trials_t.c.task_id, trials_t.c.checkpoint, trials_t.c.trial)
        .limit(TRIALS_SHOWN))]
    for info in evals:
        if info.state == TaskState.SUCCEEDED:
            info.videos = manifest_videos(layout, info.kind, info.id)[:VIDEOS_SHOWN]
    running = None
    attempt = running_task(session, task_id) if task.state == TaskState.RUNNING else None
    if attempt is not None:
        running = {"attempt": attempt.attempt, "started_at": attempt.started_at,
                   "heartbeat_at": attempt.heartbeat_at, "done": attempt.done,
                   "total": attempt.total, "info": attempt.info}
    return PolicyView(task.id, task.kind, task.label or "", task.state, dict(task.params or {}),
                      sweeps, series, checkpoints, evals, trials, running, task.updated_at)


# -- published files ----------------------------------------------------------------------------
def task_kind(session: Session, task_id: str) -> str | None:
    return session.scalar(select(tasks_t.c.kind).where(tasks_t.c.id == task_id))


def manifest_files(layout: StoreLayout, kind: str, task_id: str) -> dict[str, dict[str, Any]]:
    """path → {sha256, bytes} of a published task's ``MANIFEST.json`` ({} when unpublished)."""
    manifest = read_manifest(layout.artifact_dir(kind, task_id))
    return dict(manifest["files"]) if manifest is not None else {}


def manifest_videos(layout: StoreLayout, kind: str, task_id: str) -> list[str]:
    """The trial videos a published eval task lists in its manifest, in path order."""
    return sorted(p for p in manifest_files(layout, kind, task_id)
                  if p.lower().endswith(VIDEO_SUFFIXES))


def published_file(layout: StoreLayout, kind: str, task_id: str, relpath: str) -> Path | None:
    """The file ``relpath`` of a task's outputs, only when its manifest lists it with the size
    on disk, and it lies inside the task's folder; None otherwise."""
    files = manifest_files(layout, kind, task_id)
    entry = files.get(relpath)
    if entry is None:
        return None
    folder = layout.artifact_dir(kind, task_id).resolve()
    path = (folder / relpath).resolve()
    if not path.is_relative_to(folder) or not path.is_file():
        return None
    if path.stat().st_size != int(entry.get("bytes", -1)):
        return None
    return path


# -- change detection ---------------------------------------------------------------------------
def sweep_fingerprint(session: Session, sweep_id: int) -> tuple[Any, ...]:
    """Changes whenever a task of the sweep changes state or a trial is recorded for it."""
    in_sweep = select(links_t.c.task_id).where(links_t.c.sweep_id == sweep_id)
    tasks = session.execute(select(func.count(), func.max(tasks_t.c.updated_at))
                            .where(tasks_t.c.id.in_(in_sweep))).one()
    trials = session.scalar(select(func.count()).select_from(trials_t)
                            .where(trials_t.c.task_id.in_(in_sweep)))
    updated = session.scalar(select(SweepModel.updated_at).where(SweepModel.id == sweep_id))
    return (int(tasks[0]), tasks[1], int(trials or 0), updated)
