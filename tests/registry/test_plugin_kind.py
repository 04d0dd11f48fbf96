"""A plugin task kind planned from a recipe's ``tasks:`` section and run by ``cotrainctl run``.

The kind lives in a temporary module named in ``$COTRAINCTL_PLUGINS``; the recipe gives its
params (checked by the kind's own params model) and its inputs by cell role.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import select

ROOT = Path(__file__).resolve().parents[2]

PLUGIN = '''
"""A test plugin: counts the episodes of a dataset view and reads a trained policy's steps."""
import json

from pydantic import Field

from cotrainctl.fsutil import atomic_write_json
from cotrainctl.tasks.base import TaskKind, TaskParams, TaskResult
from cotrainctl.tasks.dataset_view import open_dataset
from cotrainctl.tasks.registry import register


class TallyParams(TaskParams):
    scale: float = Field(gt=0)
    tag: str = ""


class TallyTask(TaskKind):
    name = "tally"
    version = 7
    Params = TallyParams

    def run(self, params, ctx):
        p = self.params_of(params, TallyParams)
        episodes = open_dataset(ctx.input("data")).n_episodes
        policy = json.loads((ctx.input("policy").path / "policy.json").read_text())
        result = {"score": episodes * p.scale, "tag": p.tag, "checkpoints": policy["checkpoints"]}
        atomic_write_json(ctx.output_dir / "tally.json", result)
        return TaskResult(result)


register(TallyTask)
'''

RECIPE = """\
name: plugin-run
policy: {preset: tiny, observations: state, down_dims: [16, 32]}
train: {steps: 2, batch_size: 4, checkpoints: 1, warmup_steps: 0, device: cpu}
eval: null
datasets:
  target: {env: sim, expert: planner, demos: 2, shard_size: 2}
  test: {demos: 1}
tasks:
  - kind: tally
    params: {scale: 1.5, tag: first}
    inputs: {data: target, policy: train}
"""


def _env(tmp_path: Path) -> dict[str, str]:
    (tmp_path / "tally_plugin.py").write_text(PLUGIN)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), str(ROOT), env.get("PYTHONPATH", "")])
    env["COTRAINCTL_PLUGINS"] = "tally_plugin"
    return env


def _cli(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cotrainctl.cli.app", *args], cwd=tmp_path,
                          env=_env(tmp_path), capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_a_plugin_kind_runs_from_a_recipe(tmp_path: Path) -> None:
    (tmp_path / "r.yaml").write_text(RECIPE)
    ran = _cli(tmp_path, "run", "r.yaml", "--store", "store")
    assert ran.returncode == 0, ran.stdout + ran.stderr
    from cotrainctl.store.db import Store
    from cotrainctl.store.models import TaskModel, TaskState

    store = Store.open(tmp_path / "store")
    try:
        with store.session(readonly=True) as session:
            rows = {row.kind: row for row in session.scalars(select(TaskModel))}
    finally:
        store.dispose()
    tally = rows["tally"]
    assert tally.state == TaskState.SUCCEEDED and tally.version == 7
    assert tally.params == {"scale": 1.5, "tag": "first"}
    assert tally.summary["score"] == pytest.approx(3.0)  # 2 target episodes × 1.5
    assert tally.summary["checkpoints"] == [2]
    out = json.loads((tmp_path / "store" / "artifacts" / "tally" / tally.id / "tally.json")
                     .read_text())
    assert out["score"] == pytest.approx(3.0) and out["tag"] == "first"


@pytest.fixture
def tally_registered(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The plugin imported in this process too (as ``$COTRAINCTL_PLUGINS`` does in a CLI)."""
    _env(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib

    importlib.import_module("tally_plugin")


@pytest.mark.parametrize("change, replacement, message", [
    ("{scale: 1.5, tag: first}", "{scale: -1, tag: first}",
     "r.yaml:10: tasks.0.params.scale: must be greater than 0, got -1"),
    ("{scale: 1.5, tag: first}", "{scale: 1.5, colour: red}",
     "r.yaml:10: tasks.0.params.colour: unknown field"),
    ("kind: tally", "kind: tallly", "r.yaml:9: tasks.0.kind: must be one of "),
    ("policy: train}", "policy: trian}", "tasks[0].inputs.policy: unknown role 'trian'; known: "),
    ("policy: train}", "policy: train}\n    as: eval", "tasks[0]: role 'eval' is taken"),
])
def test_bad_extra_tasks_are_located(tally_registered: None, change: str, replacement: str,
                                     message: str) -> None:
    from cotrainctl.errors import RecipeError
    from cotrainctl.recipe.loader import load_recipe_text

    with pytest.raises(RecipeError) as info:
        load_recipe_text(RECIPE.replace(change, replacement), "r.yaml")
    assert any(message in problem for problem in info.value.problems), info.value.problems


def test_the_cli_refuses_a_bad_extra_task_and_writes_nothing(tmp_path: Path) -> None:
    (tmp_path / "r.yaml").write_text(RECIPE.replace("scale: 1.5", "scale: -1"))
    ran = _cli(tmp_path, "run", "r.yaml", "--store", "store")
    assert ran.returncode == 2, ran.stdout + ran.stderr
    assert "r.yaml:10: tasks.0.params.scale: must be greater than 0, got -1" in ran.stderr
    assert "Traceback" not in ran.stderr
    assert not (tmp_path / "store").exists()


def test_the_plan_wires_the_extra_task_by_role(tally_registered: None) -> None:
    from cotrainctl.plan.builder import build_plan
    from cotrainctl.recipe.grid import expand
    from cotrainctl.recipe.loader import load_recipe_text

    text = RECIPE.replace("eval: null\n", "finetune: {steps: 2, checkpoints: 1, variants: [sim_only]}\n"
                                           "sweep: {alpha: [0, 1]}\n").replace(
        "  test: {demos: 1}\n", "  test: {demos: 1}\n  sim: {env: sim, demos: 2, shard_size: 2}\n"
    ) + ("  - {kind: tally, as: tally_ft, params: {scale: 2.0}, "
         "inputs: {data: target, policy: finetune}}\n")
    loaded = load_recipe_text(text, "r.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    by_alpha = {plan.tasks[c.tasks["train"]].params["alpha"]: c.tasks for c in plan.cells}
    for roles in by_alpha.values():
        tally = plan.tasks[roles["tally"]]
        assert tally.kind == "tally" and tally.version == 7  # the version from the registry
        assert tally.inputs == {"data": plan.tasks[roles["train"]].inputs["target"],
                                "policy": roles["train"]}
        assert tally.params == {"scale": 1.5, "tag": "first"}
        assert tally.label.startswith("tally ← train ")
    # α = 0 is finetuned (variant sim_only), so only its cell plans the finetune's tally
    assert "tally_ft" in by_alpha[0.0] and "tally_ft" not in by_alpha[1.0]
    ft = plan.tasks[by_alpha[0.0]["tally_ft"]]
    assert ft.inputs["policy"] == by_alpha[0.0]["finetune"] and ft.params == {"scale": 2.0}
