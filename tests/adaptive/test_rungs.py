"""Training rungs and passthroughs of the ``train`` and ``eval`` kinds, in process."""

from __future__ import annotations

import json

import pytest
import torch

from cotrainctl.tasks.execute import input_ref, run_inline
from cotrainctl.testing.inputs import training_inputs
from cotrainctl.train.checkpoint import read_checkpoint

IMAGE = 40
PARAMS = {"preset": "tiny", "strategy": "vanilla", "alpha": 0.5, "steps": 6, "batch_size": 4,
          "lr": 1e-3, "warmup_steps": 1, "checkpoints": 2, "device": "cpu",
          "observations": "state", "down_dims": [16, 32]}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return training_inputs(tmp_path_factory.mktemp("datasets"), IMAGE)


def _gate(tmp_path, name: str, pruned: list[float]) -> dict:
    folder = tmp_path / name
    folder.mkdir()
    (folder / "decision.json").write_text(json.dumps({
        "rung": 0, "at_step": 2, "promoted": [], "best": None,
        "pruned": [{"alpha": a, "reason": "not in the best 1 of 2"} for a in pruned]}))
    return input_ref("select", name, folder)


def _weights(folder):
    return read_checkpoint(folder / "checkpoints" / "latest").ema_weights


def test_rungs_continue_to_the_uninterrupted_weights(tmp_path, data) -> None:
    full = run_inline("train", PARAMS, tmp_path, task_id="full", inputs=data)
    rung = run_inline("train", {**PARAMS, "stop_at": 2}, tmp_path, task_id="r0", inputs=data)
    summary = json.loads((rung / "policy.json").read_text())
    assert summary["rung"] == {"stop_at": 2, "steps": 6} and summary["latest"] == 2
    assert (rung / "resume" / "state.json").exists()
    assert {"test_loss", "action_mse"} <= set(summary["metrics"]["2"])
    gate = _gate(tmp_path, "gate0", pruned=[0.25])  # another α pruned, this one goes on
    last = run_inline("train", PARAMS, tmp_path, task_id="r1",
                      inputs={**data, "parent": input_ref("train", "r0", rung, {**PARAMS,
                                                                               "stop_at": 2}),
                              "gate": gate})
    final = json.loads((last / "policy.json").read_text())
    assert final["checkpoints"] == [3, 6] and "pruned" not in final
    a, b = _weights(full), _weights(last)
    assert all(torch.equal(a[k], b[k]) for k in a)  # the same training as one uninterrupted run
    assert final["metrics"] == json.loads((full / "policy.json").read_text())["metrics"]
    # the parent's curve is re-recorded under the last rung
    events = [json.loads(line) for line in
              (tmp_path / "work" / "r1" / "events.jsonl").read_text().splitlines()]
    assert ("test_loss", 2) in {(e["name"], e["step"]) for e in events if e["type"] == "metric"}


def test_a_pruned_alpha_passes_its_parents_checkpoint_through(tmp_path, data) -> None:
    rung = run_inline("train", {**PARAMS, "stop_at": 2}, tmp_path, task_id="p0", inputs=data)
    out = run_inline("train", PARAMS, tmp_path, task_id="p1",
                     inputs={**data, "parent": input_ref("train", "p0", rung),
                             "gate": _gate(tmp_path, "gate", pruned=[0.5])})
    summary = json.loads((out / "policy.json").read_text())
    assert summary["pruned"]["at_step"] == 2 and "rung 0" in summary["pruned"]["reason"]
    assert summary["latest"] == 2 and "rung" not in summary
    assert not (out / "resume").exists()
    a, b = _weights(rung), _weights(out)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not (tmp_path / "work" / "p1" / "checkpoints").exists()  # nothing was trained
    # its evaluation runs no trial and passes the pruning on
    ev = run_inline("eval", {"trials": 4, "render": False}, tmp_path, task_id="e1",
                    inputs={"policy": input_ref("train", "p1", out, PARAMS)})
    results = json.loads((ev / "results.json").read_text())
    assert results["pruned"] == summary["pruned"] and results["trials_run"] == 0


def test_a_stopped_alpha_passes_the_previous_round_through(tmp_path) -> None:
    policy = tmp_path / "policy"
    policy.mkdir()
    (policy / "policy.json").write_text(json.dumps({"latest": 6, "checkpoints": [6]}))
    previous = tmp_path / "round0"
    previous.mkdir()
    before = {"best_checkpoint": "latest", "success_rate": 0.1, "n_trials": 10, "se": 0.09,
              "per_checkpoint": {"latest": {"n": 10, "successes": 1, "rate": 0.1}}}
    (previous / "results.json").write_text(json.dumps(before))
    rows = [{"checkpoint": "latest", "trial": i, "success": i == 0} for i in range(10)]
    (previous / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    gate = tmp_path / "stop0"
    gate.mkdir()
    (gate / "decision.json").write_text(json.dumps({
        "round": 0, "after_trials": 10, "best": 0.25, "go_on": [0.25, 1.0],
        "stopped": [{"alpha": 0.5, "p": 0.004}]}))
    out = run_inline("eval", {"trials": 20, "upto": 20, "render": False}, tmp_path,
                     task_id="round1",
                     inputs={"policy": input_ref("train", "pol", policy, {"alpha": 0.5}),
                             "previous": input_ref("eval", "round0", previous),
                             "gate": input_ref("stop", "stop0", gate)})
    results = json.loads((out / "results.json").read_text())
    assert results["stopped"] == {"after_trials": 10, "p": 0.004, "round": 0}
    assert results["per_checkpoint"] == before["per_checkpoint"]
    assert (out / "trials.jsonl").read_text() == (previous / "trials.jsonl").read_text()
    records = [json.loads(line) for line in
               (tmp_path / "work" / "round1" / "events.jsonl").read_text().splitlines()]
    assert len([r for r in records if r["type"] == "record"]) == 10  # the store gets them all
