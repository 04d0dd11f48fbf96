"""The report's Compute section from task rows: hours, steps and trials saved, what could change."""

from __future__ import annotations

from cotrainctl.analysis.adaptive import compute_summary
from cotrainctl.analysis.results import SweepResults
from cotrainctl.report.sections.adaptive import compute_section


def _rows() -> list[dict]:
    train = {"steps": 300, "device": "cpu"}
    return [
        # rungs (stop_at) count in the hours only
        {"id": "r0", "kind": "train", "params": {**train, "stop_at": 90}, "summary": {},
         "seconds": 360.0, "label": "rung"},
        {"id": "t1", "kind": "train", "params": train, "summary": {}, "seconds": 720.0,
         "label": "train α=0.5"},
        {"id": "t2", "kind": "train", "params": train, "seconds": 0.5, "label": "train α=0.75",
         "summary": {"pruned": {"at_step": 90, "reason": "rung 0: not in the best 1 of 2"}}},
        {"id": "g", "kind": "train", "params": {**train, "device": "cuda"}, "summary": {},
         "seconds": 3600.0, "label": "train α=1"},
        {"id": "e0", "kind": "eval", "params": {"trials": 12, "upto": 4}, "seconds": 30.0,
         "summary": {"per_checkpoint": {"latest": {"n": 4}}}, "label": "round 0"},
        {"id": "e1", "kind": "eval", "params": {"trials": 12}, "seconds": 60.0,
         "summary": {"per_checkpoint": {"latest": {"n": 12}}}, "label": "eval α=0.5"},
        {"id": "e2", "kind": "eval", "params": {"trials": 12}, "seconds": 0.1,
         "summary": {"pruned": {"at_step": 90}}, "label": "eval α=0.75"},
        {"id": "e3", "kind": "eval", "params": {"trials": 12}, "seconds": 20.0,
         "summary": {"per_checkpoint": {"latest": {"n": 4}},
                     "stopped": {"after_trials": 4, "p": 0.03}}, "label": "eval α=1"},
    ]


def test_compute_summary_counts_what_was_not_run() -> None:
    summary = compute_summary(_rows())
    assert summary.policies == 3 and summary.steps_full == 900 and summary.steps_run == 690
    assert summary.trials_full == 36 and summary.trials_run == 16
    train = next(k for k in summary.kinds if k.kind == "train")
    assert train.tasks == 4 and abs(train.gpu_hours - 1.0) < 1e-9
    assert abs(train.cpu_hours - (360 + 720 + 0.5) / 3600) < 1e-9
    assert summary.pruned == [("train α=0.75", 90, "rung 0: not in the best 1 of 2")]
    assert summary.could_change == [("eval α=1", 4, 0.03)]


def test_the_section_shows_hours_savings_and_the_stopped_work() -> None:
    section = compute_section(SweepResults(name="s", compute=_rows()))
    tables = {t.name: t for t in section.tables}
    assert set(tables) == {"compute_hours", "compute_saved", "compute_pruned", "compute_stopped"}
    saved = tables["compute_saved"].rows
    assert saved[0][:4] == ["training steps", 900, 690, 210] and saved[0][4] == "1.30×"
    assert saved[1][:4] == ["evaluation trials", 36, 16, 20] and saved[1][4] == "2.25×"
    assert any("1 stopped evaluations had a posterior probability above 1%" in t
               for t in section.text)
    assert compute_section(SweepResults(name="empty")).missing


def test_a_plain_sweep_gets_hours_only() -> None:
    rows = [r for r in _rows() if r["id"] in ("t1", "e1")]
    section = compute_section(SweepResults(name="plain", compute=rows))
    assert [t.name for t in section.tables] == ["compute_hours"]
