"""The shipped ``eval`` kind on real checkpoints in the Drake target environment."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluate"))

from eval_checkpoints import write_tiny_train_output  # noqa: E402

from cotrainctl.tasks.execute import input_ref, run_inline  # noqa: E402


@pytest.mark.parametrize("n_envs", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_eval_kind_rolls_out_every_checkpoint_in_target(tmp_path: Path, n_envs: int) -> None:
    train = write_tiny_train_output(tmp_path / "train", steps=(10, 20), image_size=40)
    params = {"env": "target", "trials": 3, "time_limit_s": 1.5, "image_size": 40,
              "prune": "none", "seed": 3, "n_envs": n_envs, "video_trials": 1}
    artifact = run_inline("eval", params, tmp_path, task_id="ev",
                          inputs={"policy": input_ref("train", "tr", train)})
    results = json.loads((artifact / "results.json").read_text())
    assert set(results["per_checkpoint"]) == {"10", "20"}
    assert all(row["n"] == 3 for row in results["per_checkpoint"].values())
    assert results["best_checkpoint"] in (10, 20) and results["n_trials"] == 3
    rows = [json.loads(line) for line in (artifact / "trials.jsonl").read_text().splitlines()]
    assert len(rows) == 6
    assert sorted(p.name for p in (artifact / "videos").iterdir()) == ["10", "20"]
    assert (artifact / "videos" / "20" / "trial_0000.gif").stat().st_size > 1000
    for row in rows:
        # an untrained policy does not solve the task in 1.5 s
        assert row["success"] is False and row["failure_reason"] in ("timeout", "missed_goal",
                                                                     "off_table")
        assert row["duration_s"] <= 1.5 + 1e-9
        assert row["initial_condition"]["pusher_xy"] == [0.587, 0.15]
    # both checkpoints faced the same initial conditions
    by_trial = {}
    for row in rows:
        by_trial.setdefault(row["trial"], []).append(json.dumps(row["initial_condition"]))
    assert all(len(set(v)) == 1 for v in by_trial.values())
    manifest = json.loads((artifact / "MANIFEST.json").read_text())
    assert manifest["summary"]["best_checkpoint"] == results["best_checkpoint"]
