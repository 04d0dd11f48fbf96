"""Recording what tasks report: ``events.jsonl`` in a task's workdir → metrics, trials, records.

The coordinator reads each file from the offset it reached last time (kept in the task row) and
upserts by key, so an event a resumed task writes again is stored once.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from sqlalchemy import delete, insert, select, tuple_, update
from sqlalchemy.orm import Session

from cotrainctl.store.models import MetricModel, RecordModel, TaskModel, TrialModel, table
from cotrainctl.tasks.base import EVENTS_FILE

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
    for event in events:
        kind = event.get("type")
        if kind == "metric":
            metrics[(event["name"], int(event["step"]))] = float(event["value"])
        elif kind == "record" and event.get("table") == "trials":
            data = dict(event["data"])
            trials[(str(data.get("checkpoint", "")), int(data["trial"]))] = data
        elif kind == "record":
            records[(event["table"], str(event["key"]))] = event["data"]
    if metrics:
        upsert_metrics(session, task_id, metrics)
    if trials:
        upsert_trials(session, task_id, list(trials.values()))
    if records:
        keys = list(records)
        session.execute(delete(RecordModel).where(
            RecordModel.task_id == task_id,
            tuple_(RecordModel.table, RecordModel.key).in_(keys)))
        session.execute(insert(RecordModel), [{"task_id": task_id, "table": t, "key": k,
                                               "data": d} for (t, k), d in records.items()])
    session.execute(update(tasks).where(tasks.c.id == task_id).values(events_offset=new_offset))
    return len(events)


def upsert_metrics(session: Session, task_id: str, metrics: dict[tuple[str, int], float]) -> None:
    keys = list(metrics)
    for start in range(0, len(keys), 400):
        part = keys[start:start + 400]
        session.execute(delete(MetricModel).where(
            MetricModel.task_id == task_id, tuple_(MetricModel.name, MetricModel.step).in_(part)))
    session.execute(insert(MetricModel), [{"task_id": task_id, "name": n, "step": s,
                                           "value": v} for (n, s), v in metrics.items()])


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
    keys = [(r["checkpoint"], r["trial"]) for r in rows]
    for start in range(0, len(keys), 400):
        session.execute(delete(TrialModel).where(
            TrialModel.task_id == task_id,
            tuple_(TrialModel.checkpoint, TrialModel.trial).in_(keys[start:start + 400])))
    session.execute(insert(TrialModel), rows)
