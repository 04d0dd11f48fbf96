"""The shipped ``eval`` kind on real checkpoints in the Drake target environment."""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluate"))

from eval_checkpoints import write_tiny_train_output  # noqa: E402

from cotrainctl.runners.execute import input_ref, run_inline  # noqa: E402


def test_eval_kind_rolls_out_every_checkpoint_in_target(tmp_path: Path) -> None:
    train = write_tiny_train_output(tmp_path / "train", steps=(10, 20), image_size=40)
    params = {"env": "target", "trials": 2, "time_limit_s": 1.5, "image_size": 40,
              "prune": "none", "seed": 3}
    artifact = run_inline("eval", params, tmp_path, task_id="ev",
                          inputs={"policy": input_ref("train", "tr", train)})
    results = json.loads((artifact / "results.json").read_text())
    assert set(results["per_checkpoint"]) == {"10", "20"}
    assert all(row["n"] == 2 for row in results["per_checkpoint"].values())
    assert results["best_checkpoint"] in (10, 20) and results["n_trials"] == 2
    rows = [json.loads(line) for line in (artifact / "trials.jsonl").read_text().splitlines()]
    assert len(rows) == 4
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
