"""A small adaptive sweep of the real kinds through ``cotrainctl run`` (``-m slow``, a few
minutes on 2 cores): the coordinator is killed once a ``select`` gate has decided, the next
run finishes the sweep, and the decision taken before the kill is the one the rungs follow."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sqlalchemy import select

from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, TaskModel, TaskState

REPO = Path(__file__).resolve().parents[2]
RECIPE = """\
name: tiny_adaptive
policy: {preset: tiny, observations: state, down_dims: [16, 32]}
train: {steps: 30, batch_size: 16, lr: 1.0e-3, warmup_steps: 5, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: 2, shard_size: 2}
  sim: {env: sim, expert: planner, demos: 3, shard_size: 3}
  test: {demos: 1}
sweep:
  alpha: [0, 0.25, 0.5, 0.75, 1]
  adaptive:
    rungs: [0.5]
    eta: 2
    stop: {threshold: 0.2, rounds: [1, 1]}
eval: {env: target, trials: 2, time_limit_s: 8, checkpoints: latest, prune: none}
"""


def _run(recipe: Path, store: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "cotrainctl.cli.app", "run", str(recipe),
                             "--store", str(store)], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})


def _decisions(store: Path) -> dict[str, str]:
    return {p.parent.name: p.read_text()
            for p in (store / "artifacts" / "select").glob("*/decision.json")
            if (p.parent / "MANIFEST.json").exists()}


@pytest.mark.slow
def test_an_adaptive_sweep_survives_a_kill_and_keeps_its_decisions(tmp_path: Path) -> None:
    recipe, store = tmp_path / "tiny.yaml", tmp_path / "store"
    recipe.write_text(RECIPE)
    first = _run(recipe, store)
    deadline = time.time() + 600
    while not _decisions(store) and first.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    before = _decisions(store)
    assert before, "no select gate finished before the first run ended"
    if first.poll() is None:
        first.send_signal(signal.SIGKILL)
    first.wait(timeout=60)
    second = _run(recipe, store)
    output = second.communicate(timeout=900)[0]
    assert second.returncode == 0, output
    assert {k: v for k, v in _decisions(store).items() if k in before} == before
    handle = Store.open(store)
    with handle.session(readonly=True) as session:
        tasks = {t.id: t for t in session.scalars(select(TaskModel))}
        gate_attempts = [a for a in session.scalars(select(AttemptModel))
                         if a.task_id in before and a.state == TaskState.SUCCEEDED]
    handle.dispose()
    assert {t.state for t in tasks.values()} == {TaskState.SUCCEEDED}
    assert len(gate_attempts) == len(before)  # the gate ran once: its output was kept
    decision = json.loads(next(iter(before.values())))
    pruned = {p["alpha"] for p in decision["pruned"]}
    assert pruned and 0.0 not in pruned and 1.0 not in pruned
    finals = [t for t in tasks.values() if t.kind == "train" and "stop_at" not in t.params]
    assert len(finals) == 5
    for task in finals:
        policy = json.loads((store / "artifacts" / "train" / task.id / "policy.json")
                            .read_text())
        assert bool(policy.get("pruned")) == (task.params["alpha"] in pruned)
        assert policy["latest"] == (15 if task.params["alpha"] in pruned else 30)
    evals = [t for t in tasks.values() if t.kind == "eval" and "upto" not in t.params]
    for task in evals:
        results = json.loads((store / "artifacts" / "eval" / task.id / "results.json")
                             .read_text())
        assert results.get("pruned") or results["trials_run"] in (1, 2)
    assert sum(1 for t in evals if t.summary.get("pruned")) == len(pruned)
