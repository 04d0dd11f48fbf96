"""A kind declares what it produces, and the platform learns a new kind from its registration.

Two kinds from a temporary module, ``distill`` (produces a policy) and ``judge`` (produces an
evaluation), are registered through ``tasks.registry.register``; a sweep whose cell plays
them as ``distill`` / ``eval_distill`` is recorded in a real store, and the store's results,
``store gc --keep chosen``, ``cotrainctl record`` and ``cotrainctl export`` each treat the
distilled policy as a policy, with no list of kinds edited anywhere.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from cotrainctl.plan.builder import Cell, Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.settings.coords import CellCoords
from cotrainctl.store.db import Store
from cotrainctl.store.events import upsert_trials
from cotrainctl.store.gc import KeepChosen, apply_gc, plan_gc
from cotrainctl.store.models import TaskModel, TaskState
from cotrainctl.store.results import load_sweep_results
from cotrainctl.store.writes import record_artifacts, record_plan
from cotrainctl.tasks.base import DATASET, EVALUATION, POLICY
from cotrainctl.tasks.registry import KINDS, kinds_producing
from cotrainctl.workdir import CHECKPOINTS_DIR, write_manifest

PLUGIN = '''
"""Two test kinds: a policy maker and its judge (never run here)."""
from cotrainctl.tasks.base import EVALUATION, POLICY, TaskKind, TaskParams, TaskResult
from cotrainctl.tasks.registry import register


class DistillParams(TaskParams):
    steps: int = 1


class DistillTask(TaskKind):
    name = "distill"
    Params = DistillParams
    produces = frozenset({POLICY})

    def run(self, params, ctx):
        return TaskResult()


class JudgeTask(TaskKind):
    name = "judge"
    Params = DistillParams
    produces = frozenset({EVALUATION})

    def run(self, params, ctx):
        return TaskResult()


register(DistillTask)
register(JudgeTask)
'''
SWEEP = "distilled"
CHOSEN, OTHER = "2", "1"


@pytest.fixture
def plugin_kinds(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Import the temporary module (it registers both kinds); unregister them after."""
    folder = tmp_path / "plugin"
    folder.mkdir()
    (folder / "distill_plugin.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(folder))
    importlib.import_module("distill_plugin")
    try:
        yield
    finally:
        KINDS.unregister("distill")
        KINDS.unregister("judge")
        sys.modules.pop("distill_plugin", None)


def _record_sweep(store: Store) -> tuple[str, str]:
    """A one-cell sweep: ``distill`` (published, checkpoints 1, 2 and latest) and its
    ``eval_distill`` judge (succeeded, chose checkpoint 2, 4 trials of which 3 succeeded)."""
    distill = TaskSpec("distill", 1, {"steps": 3}, {}, "distill")
    judge = TaskSpec("judge", 1, {"steps": 1}, {"policy": distill.id}, "judge ← distill")
    cell = Cell(0, CellCoords(target_demos=4, sim_demos=8, alpha=0.5, alpha_label="0.5"),
                {"distill": distill.id, "eval_distill": judge.id})
    record_plan(store, Plan(SWEEP, [cell], {distill.id: distill, judge.id: judge}),
                recipe_text=f"name: {SWEEP}\n")
    folder = store.layout.artifact_dir("distill", distill.id)
    for step in (OTHER, CHOSEN, "latest"):
        (folder / CHECKPOINTS_DIR / step).mkdir(parents=True)
        (folder / CHECKPOINTS_DIR / step / "model.pt").write_bytes(step.encode() * 1000)
    write_manifest(folder, {})
    with store.session() as session:
        record_artifacts(session, distill.id, folder)
        session.query(TaskModel).filter(TaskModel.id.in_([distill.id, judge.id])).update(
            {"state": TaskState.SUCCEEDED}, synchronize_session=False)
        session.query(TaskModel).filter(TaskModel.id == judge.id).update(
            {"summary": {"best_checkpoint": CHOSEN}}, synchronize_session=False)
        upsert_trials(session, judge.id, [{"checkpoint": CHOSEN, "trial": i, "success": i < 3}
                                          for i in range(4)])
    return distill.id, judge.id


def test_the_registry_lists_kinds_by_what_they_produce(plugin_kinds: None) -> None:
    # other tests of this process may have registered kinds of their own: compare by member
    policies, evaluations = kinds_producing(POLICY), kinds_producing(EVALUATION)
    assert {"train", "finetune", "distill"} <= policies and "judge" not in policies
    assert {"eval", "judge"} <= evaluations and "distill" not in evaluations
    assert {"datagen", "import", "dataset"} <= kinds_producing(DATASET)
    assert kinds_producing(POLICY, shipped_only=True) == {"train", "finetune"}
    with pytest.raises(ValueError, match="unknown output 'weights'"):
        kinds_producing("weights")


def test_results_gc_record_and_export_see_a_new_policy_kind(
        plugin_kinds: None, store_dir: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.cli.test_cli_core import cli

    store = Store.open(store_dir)
    try:
        distill, judge = _record_sweep(store)
        with store.session(readonly=True) as session:
            results = load_sweep_results(session, SWEEP)
        [policy] = results.policies  # the distilled policy, paired with its judge by role
        assert (policy.policy_id, policy.eval_id) == (distill, judge)
        assert (policy.n_trials, policy.n_success, str(policy.best_checkpoint)) == (4, 3, CHOSEN)

        keep = KeepChosen(kinds_producing(POLICY), kinds_producing(EVALUATION))
        with store.session(readonly=True) as session:
            plan = plan_gc(session, store.layout, keep_chosen=keep)
        [prune] = plan.prunes
        assert (prune.task_id, prune.checkpoints, prune.kept) == (distill, [OTHER],
                                                                  [CHOSEN, "latest"])
        apply_gc(store, plan)
        checkpoints = store.layout.artifact_dir("distill", distill) / CHECKPOINTS_DIR
        assert sorted(p.name for p in checkpoints.iterdir()) == [CHOSEN, "latest"]
    finally:
        store.dispose()

    trials = tmp_path / "trials.csv"
    trials.write_text("trial,success\n0,s\n1,f\n")
    code, out, err = cli(monkeypatch, capsys, "record", distill[:12], "--trials", str(trials),
                         "--store", str(store_dir))
    assert code == 0, err
    assert "recorded 2 real trials" in out
    code, _, err = cli(monkeypatch, capsys, "record", judge[:12], "--trials", str(trials),
                       "--store", str(store_dir))
    assert code == 2 and "a judge task" in err and "distill, finetune" in err

    code, _, err = cli(monkeypatch, capsys, "export", judge[:12], "-o", str(tmp_path / "b"),
                       "--store", str(store_dir))
    assert code == 2 and "kind that produces policies (distill, finetune" in err
    code, _, err = cli(monkeypatch, capsys, "export", distill[:12], "-o", str(tmp_path / "b"),
                       "--store", str(store_dir))
    # taken as a policy: the export reads its folder (whose checkpoints are no real ones)
    assert code == 2 and f"no checkpoints under {checkpoints.parent}" in err, err
