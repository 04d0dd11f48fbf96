"""A diverged metric (NaN, inf) is kept as a record instead of failing the whole ingestion."""

from __future__ import annotations

import json
import math

from sqlalchemy import select

from cotrainctl.plan.builder import Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.store.db import Store
from cotrainctl.store.events import ingest_events
from cotrainctl.store.models import MetricModel, RecordModel
from cotrainctl.store.writes import record_plan
from cotrainctl.tasks.base import EVENTS_FILE


def _write(workdir, events) -> None:  # type: ignore[no-untyped-def]
    workdir.mkdir(parents=True, exist_ok=True)
    with open(workdir / EVENTS_FILE, "a") as fh:
        for event in events:
            fh.write(json.dumps(event) + "\n")  # json writes NaN / Infinity as Python does


def test_nonfinite_metrics_are_recorded_and_finite_ones_stored(tmp_path) -> None:
    store = Store.open(tmp_path / "store")
    spec = TaskSpec("steps", 1, {"steps": 1}, {}, "t")
    record_plan(store, Plan("nan", [], {spec.id: spec}))
    workdir = store.layout.workdir(spec.id)
    _write(workdir, [{"type": "metric", "name": "train_loss", "step": s, "value": v}
                     for s, v in ((0, 1.0), (10, math.nan), (20, math.inf), (30, 0.5))])
    with store.session() as session:
        assert ingest_events(session, spec.id, workdir) == 4
    _write(workdir, [{"type": "metric", "name": "train_loss", "step": 40, "value": math.nan}])
    with store.session() as session:
        assert ingest_events(session, spec.id, workdir) == 1
    with store.session(readonly=True) as session:
        stored = session.execute(select(MetricModel.step, MetricModel.value)
                                 .order_by(MetricModel.step)).all()
        record = session.scalar(select(RecordModel.data).where(
            RecordModel.table == "nonfinite_metrics"))
    assert [tuple(r) for r in stored] == [(0, 1.0), (30, 0.5)]
    assert record == {"name": "train_loss", "count": 3, "steps": [10, 20, 40],
                      "values": ["nan", "inf", "nan"]}
