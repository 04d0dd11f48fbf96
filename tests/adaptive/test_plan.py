"""Planning ``sweep.adaptive``: rungs, gates and rounds as static tasks; recipe errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from cotrainctl.plan.builder import build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe, load_recipe_text

REPO = Path(__file__).resolve().parents[2]


def _plan(path: Path):
    loaded = load_recipe(path)
    return build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))


def test_the_adaptive_quickstart_plans_rungs_gates_and_rounds() -> None:
    plan = _plan(REPO / "recipes" / "quickstart_adaptive.yaml")
    twin = _plan(REPO / "recipes" / "quickstart_adaptive_full.yaml")
    assert len(plan.cells) == len(twin.cells) == 10
    counts = plan.counts()
    # 2 families (one per seed) of 5 α: 2 rungs, 1 select, 3 evaluation rounds, 2 stop gates
    assert counts["train"] == 20 and counts["select"] == 2
    assert counts["eval"] == 30 and counts["stop"] == 4
    # the datasets are the full grid's: the same tasks
    data = {t for t, s in plan.tasks.items() if s.kind in ("datagen", "dataset")}
    assert data == {t for t, s in twin.tasks.items() if s.kind in ("datagen", "dataset")}
    for cell in plan.cells:
        train = plan.tasks[cell.tasks["train"]]
        assert "stop_at" not in train.params and train.params["steps"] == 300
        parent = plan.tasks[train.inputs["parent"]]
        assert parent.params["stop_at"] == 90 and plan.tasks[train.inputs["gate"]].kind == "select"
        gate = plan.tasks[train.inputs["gate"]]
        assert train.inputs["parent"] in gate.inputs.values()
        ev = plan.tasks[cell.tasks["eval"]]
        assert "upto" not in ev.params and ev.inputs["policy"] == train.id
        previous = plan.tasks[ev.inputs["previous"]]
        assert previous.params["upto"] == 8 and plan.tasks[ev.inputs["gate"]].kind == "stop"
    for spec in plan.topological():  # inputs come first
        index = list(plan.tasks).index(spec.id)
        assert all(list(plan.tasks).index(dep) < index for dep in spec.inputs.values())


def test_cells_that_differ_only_in_alpha_share_their_gates() -> None:
    plan = _plan(REPO / "recipes" / "quickstart_adaptive.yaml")
    gates: dict[tuple, set[str]] = {}
    for cell in plan.cells:
        key = (cell.coords["sim_demos"], cell.coords["seed"])
        train = plan.tasks[cell.tasks["train"]]
        gates.setdefault(key, set()).add(train.inputs["gate"])
    assert all(len(g) == 1 for g in gates.values()) and len(gates) == 2


BAD = """\
name: bad
datasets: {target: {demos: 2}, sim: {demos: 3}}
sweep:
  alpha: [0, 1]
  adaptive:
    rungs: [1.5]
"""


def test_a_bad_rung_is_a_usage_error_naming_the_line(tmp_path: Path) -> None:
    recipe = tmp_path / "bad.yaml"
    recipe.write_text(BAD)
    result = subprocess.run([sys.executable, "-m", "cotrainctl.cli.app", "validate",
                             str(recipe)], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 2
    assert f"{recipe}:6: sweep.adaptive.rungs" in result.stderr and "1.5" in result.stderr
    assert "Traceback" not in result.stderr + result.stdout


def test_adaptive_refuses_finetuning() -> None:
    import pytest

    from cotrainctl.errors import UsageError

    text = BAD.replace("[1.5]", "[0.5]") + "finetune: {steps: 10}\n"
    with pytest.raises(UsageError, match="sweep.adaptive needs a simulated evaluation"):
        load_recipe_text(text, "r.yaml")
