"""Recording what tasks report: ``events.jsonl`` in a task's workdir → metrics, trials, records.

The coordinator reads each file from the offset it reached last time (kept in the task row) and
upserts by key, so an event a resumed task writes again is stored once. On SQLite and
PostgreSQL an upsert is one ``INSERT … ON CONFLICT DO UPDATE``; other databases delete the
keys and insert them again in the same transaction.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from sqlalchemy import Table, delete, insert, select, tuple_, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from cotrainctl.store.models import MetricModel, RecordModel, TaskModel, TrialModel, table
from cotrainctl.workdir import EVENTS_FILE

TRIAL_COLUMNS = ("success", "failure_reason", "position_error_m", "angle_error_rad",
                 "duration_s", "real", "note")


def read_new_events(path: Path, offset: int) -> tuple[list[dict[str, Any]], int]:
    """Complete lines written after ``offset``; returns the events and the new offset."""
    try:
        with open(path, "rb") as fh:
            fh.seek(offset)
            data = fh.read()
    except OSError:
        return [], offset
    end = data.rfind(b"\n")
    if end < 0:
        return [], offset
    events = []
    for line in data[: end + 1].splitlines():
        if line.strip():
            try:
                events.append(json.loads(line))
            except ValueError:
                continue  # a torn line from a killed writer
    return events, offset + end + 1


def _merge_nonfinite(session: Session, task_id: str, name: str, seen: dict[str, Any],
                     ) -> dict[str, Any]:
    """This batch's non-finite values of one metric added to those already recorded."""
    records = table(RecordModel)
    before = session.scalar(select(records.c.data).where(
        records.c.task_id == task_id, records.c.table == "nonfinite_metrics",
        records.c.key == name))
    if not before:
        return seen
    return {"name": name, "count": int(before.get("count", 0)) + seen["count"],
            "steps": (list(before.get("steps", [])) + seen["steps"])[:10],
            "values": (list(before.get("values", [])) + seen["values"])[:10]}


def ingest_events(session: Session, task_id: str, workdir: Path) -> int:
    """Store the task's new events; returns how many were read."""
    path = workdir / EVENTS_FILE
    if not path.exists():
        return 0
    tasks = table(TaskModel)
    offset = session.scalar(select(tasks.c.events_offset).where(tasks.c.id == task_id)) or 0
    events, new_offset = read_new_events(path, offset)
    if new_offset < offset or not events:
        return 0
    metrics: dict[tuple[str, int], float] = {}
    trials: dict[tuple[str, int], dict[str, Any]] = {}
    records: dict[tuple[str, str], dict[str, Any]] = {}
    nonfinite: dict[str, dict[str, Any]] = {}
    for event in events:
        kind = event.get("type")
        if kind == "metric":
            value = float(event["value"])
            if not math.isfinite(value):
                # a diverged loss (NaN, inf): the metrics column cannot hold it (SQLite stores
                # NaN as NULL); kept as a record that names the metric and its first steps
                seen = nonfinite.setdefault(event["name"], {"name": event["name"], "count": 0,
                                                            "steps": [], "values": []})
                seen["count"] += 1
                if len(seen["steps"]) < 10:
                    seen["steps"].append(int(event["step"]))
                    seen["values"].append(str(value))
                continue
            metrics[(event["name"], int(event["step"]))] = value
        elif kind == "record" and event.get("table") == "trials":
            data = dict(event["data"])
            trials[(str(data.get("checkpoint", "")), int(data["trial"]))] = data
        elif kind == "record":
            records[(event["table"], str(event["key"]))] = event["data"]
    if metrics:
        upsert_metrics(session, task_id, metrics)
    if trials:
        upsert_trials(session, task_id, list(trials.values()))
    for name, seen in nonfinite.items():
        records[("nonfinite_metrics", name)] = _merge_nonfinite(
            session, task_id, name, seen)
    if records:
        upsert(session, table(RecordModel), ("task_id", "table", "key"), [
            {"task_id": task_id, "table": t, "key": k, "data": d}
            for (t, k), d in records.items()])
    session.execute(update(tasks).where(tasks.c.id == task_id).values(events_offset=new_offset))
    return len(events)


def upsert(session: Session, target: Table, key: tuple[str, ...],
           rows: list[dict[str, Any]]) -> None:
    """Insert ``rows`` into ``target``, replacing the rows with the same ``key`` columns.

    ``key`` is the table's primary key or a unique constraint; of rows with the same key the
    last one wins.
    """
    rows = list({tuple(r[c] for c in key): r for r in rows}.values())
    if not rows:
        return
    dialect = session.get_bind().dialect.name
    if dialect in ("sqlite", "postgresql"):
        module = sqlite if dialect == "sqlite" else postgresql
        statement = module.insert(target)
        changed = [c for c in rows[0] if c not in key]
        statement = statement.on_conflict_do_update(
            index_elements=list(key),
            set_={c: statement.excluded[c] for c in changed}) if changed else \
            statement.on_conflict_do_nothing(index_elements=list(key))
        for start in range(0, len(rows), 500):
            session.execute(statement, rows[start:start + 500])
        return
    fixed = {c: rows[0][c] for c in key if all(r[c] == rows[0][c] for r in rows)}
    varying = [c for c in key if c not in fixed]
    for start in range(0, len(rows), 400):
        part = rows[start:start + 400]
        condition = [target.c[c] == v for c, v in fixed.items()]
        if varying:
            condition.append(tuple_(*(target.c[c] for c in varying)).in_(
                [tuple(r[c] for c in varying) for r in part]))
        session.execute(delete(target).where(*condition))
    session.execute(insert(target), rows)


def upsert_metrics(session: Session, task_id: str, metrics: dict[tuple[str, int], float]) -> None:
    """Insert or replace metrics keyed by (name, step)."""
    upsert(session, table(MetricModel), ("task_id", "name", "step"), [
        {"task_id": task_id, "name": n, "step": s, "value": v}
        for (n, s), v in metrics.items()])


def upsert_trials(session: Session, task_id: str, trials: list[dict[str, Any]]) -> None:
    """Insert or replace trials keyed by (checkpoint, trial); extra fields go to ``data``."""
    rows = []
    for trial in trials:
        row = {"task_id": task_id, "checkpoint": str(trial.get("checkpoint", "")),
               "trial": int(trial["trial"]), "success": bool(trial["success"]),
               "real": bool(trial.get("real", False))}
        for column in TRIAL_COLUMNS[1:]:
            if column != "real":
                row[column] = trial.get(column)
        row["data"] = {k: v for k, v in trial.items()
                       if k not in TRIAL_COLUMNS and k not in ("checkpoint", "trial")}
        rows.append(row)
    upsert(session, table(TrialModel), ("task_id", "checkpoint", "trial"), rows)
