"""The Success per checkpoint section: a row per evaluated checkpoint with its SE, the chosen
one marked, and a curve per policy; absent (with what it needs) when no evaluation ran two."""

from __future__ import annotations

import math

from cotrainctl.analysis.results import PolicyResult, SweepResults
from cotrainctl.report.sections.checkpoints import checkpoint_success_section
from cotrainctl.settings.coords import CellCoords


def _policy(per_checkpoint: dict[str, dict[str, int]], best: int) -> PolicyResult:
    n, successes = per_checkpoint[str(best)]["n"], per_checkpoint[str(best)]["successes"]
    return PolicyResult(policy_id="p" * 64, eval_id="e" * 64,
                        coords=CellCoords(alpha=1.0, target_demos=300),
                        n_trials=n, n_success=successes, best_checkpoint=best,
                        per_checkpoint=per_checkpoint, train_params={"seed": 0})


def test_every_checkpoint_gets_a_row_with_its_standard_error() -> None:
    curve = {"2000": {"n": 50, "successes": 10}, "4000": {"n": 50, "successes": 33},
             "6000": {"n": 50, "successes": 43}, "8000": {"n": 50, "successes": 49}}
    section = checkpoint_success_section(SweepResults(name="s", policies=[_policy(curve, 8000)]))
    assert not section.missing and len(section.figures) == 1
    (table,) = section.tables
    assert [row[1] for row in table.rows] == [2000, 4000, 6000, 8000]
    assert table.rows[1][2] == "33/50" and table.rows[1][3] == "0.660"
    assert table.rows[1][4] == f"{math.sqrt(0.66 * 0.34 / 50):.3f}"
    assert [row[5] for row in table.rows] == ["", "", "", "★"]


def test_one_checkpoint_is_not_a_curve() -> None:
    policy = _policy({"8000": {"n": 50, "successes": 40}}, 8000)
    section = checkpoint_success_section(SweepResults(name="s", policies=[policy]))
    assert section.missing and not section.tables and not section.figures
