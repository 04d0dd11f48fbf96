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
    assert len(plan.cells) == len(twin.cells) == 18
    counts = plan.counts()
    # 6 families (3 |D_S| × 2 seeds) of 3 α: the 2 cotrained α train in 2 rungs with 1 select,
    # the α = 1 baseline in one task; 3 evaluation rounds per α with 2 stop gates
    assert counts["train"] == 6 * (2 * 2 + 1) and counts["select"] == 6
    assert counts["eval"] == 6 * 3 * 3 and counts["stop"] == 6 * 2
    # the datasets are the full grid's: the same tasks
    data = {t for t, s in plan.tasks.items() if s.kind in ("datagen", "dataset")}
    assert data == {t for t, s in twin.tasks.items() if s.kind in ("datagen", "dataset")}
    twin_trains = {twin.tasks[c.tasks["train"]].id for c in twin.cells}
    for cell in plan.cells:
        train = plan.tasks[cell.tasks["train"]]
        assert "stop_at" not in train.params and train.params["steps"] == 3000
        if cell.coords.alpha == 1.0:
            # the baseline is the full grid's own training task, not ranked, not gated
            assert train.id in twin_trains
            assert "parent" not in train.inputs and "gate" not in train.inputs
        else:
            parent = plan.tasks[train.inputs["parent"]]
            assert parent.params["stop_at"] == 900
            gate = plan.tasks[train.inputs["gate"]]
            assert gate.kind == "select" and train.inputs["parent"] in gate.inputs.values()
            assert train.id not in twin_trains
        ev = plan.tasks[cell.tasks["eval"]]
        assert "upto" not in ev.params and ev.inputs["policy"] == train.id
        previous = plan.tasks[ev.inputs["previous"]]
        assert previous.params["upto"] == 16 and plan.tasks[ev.inputs["gate"]].kind == "stop"
    for spec in plan.topological():  # inputs come first
        index = list(plan.tasks).index(spec.id)
        assert all(list(plan.tasks).index(dep) < index for dep in spec.inputs.values())


def test_cells_that_differ_only_in_alpha_share_their_gates() -> None:
    plan = _plan(REPO / "recipes" / "quickstart_adaptive.yaml")
    gates: dict[tuple, set[str]] = {}
    for cell in plan.cells:
        key = (cell.coords.sim_demos, cell.coords.seed)
        train = plan.tasks[cell.tasks["train"]]
        if "gate" in train.inputs:  # the α = 1 baseline has none
            gates.setdefault(key, set()).add(train.inputs["gate"])
    assert all(len(g) == 1 for g in gates.values()) and len(gates) == 6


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


PROTECT = """\
name: protect
datasets: {target: {demos: 2}, sim: {demos: 30}}
train: {steps: 100}
sweep:
  alpha: [0, natural, 0.25, 0.5, 1]
  adaptive: {rungs: [0.5]%s}
eval: {trials: 8}
%s"""


def _gated(text: str) -> dict[str, bool]:
    """α label → whether its final training is gated (ranked) in the recipe's plan."""
    loaded = load_recipe_text(text, "r.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    return {cell.coords.alpha_label: "gate" in plan.tasks[cell.tasks["train"]].inputs
            for cell in plan.cells}


def test_the_natural_alpha_trains_to_the_end_when_the_report_fits_power_laws() -> None:
    # the power-law points are the natural-α policies: ranking it could prune one of them
    assert _gated(PROTECT % ("", "")) == {"0": False, "natural": False, "0.25": True,
                                          "0.5": True, "1": False}
    # a report without power laws ranks it like any other α
    assert _gated(PROTECT % ("", "report: {power_laws: []}\n"))["natural"] is True
    # an explicit list wins either way
    explicit = _gated(PROTECT % (", protect: [0.25]", ""))
    assert explicit["0.25"] is False and explicit["natural"] is True
    assert _gated(PROTECT % (", protect: []", ""))["natural"] is True


def test_a_protected_value_out_of_range_is_a_located_usage_error() -> None:
    import pytest

    from cotrainctl.errors import UsageError

    with pytest.raises(UsageError, match=r"r\.yaml:6: sweep\.adaptive\.protect.*in \[0, 1\], got 1\.5"):
        load_recipe_text(PROTECT % (", protect: [1.5]", ""), "r.yaml")


def test_the_full_twin_is_the_quickstart_plus_a_target_only_policy_per_sim_size() -> None:
    twin = _plan(REPO / "recipes" / "quickstart_adaptive_full.yaml")
    quickstart = _plan(REPO / "recipes" / "quickstart.yaml")
    theirs = {t for c in quickstart.cells for t in c.tasks.values()}
    ours = {t for c in twin.cells for t in c.tasks.values()}
    assert theirs < ours
    # the quickstart trains α = 1 once per seed (beside |D_S| = 25); the twin per cell
    extra = {(c.coords.alpha, c.coords.sim_demos, c.coords.seed)
             for c in twin.cells if set(c.tasks.values()) - theirs}
    assert extra == {(1.0, d, s) for d in (100, 400) for s in (0, 1)}


SEQUENTIAL = PROTECT % (", stop: {rule: sequential, error: 0.1}", "")


def test_the_sequential_rule_plans_eight_rounds_with_its_params() -> None:
    loaded = load_recipe_text(SEQUENTIAL, "r.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    gates = [t for t in plan.tasks.values() if t.kind == "stop"]
    # one cell family, eval.trials 8 in eight rounds of 1: seven gates
    assert sorted(g.params["after_trials"] for g in gates) == list(range(1, 8))
    assert all(g.params["rule"] == "sequential" and g.params["error"] == 0.1
               and g.params["cap"] == 8 and "threshold" not in g.params for g in gates)
    bayesian = load_recipe_text(PROTECT % ("", ""), "r.yaml")
    plain = build_plan(bayesian.recipe, expand(bayesian.recipe, bayesian.source))
    # the Bayesian gates are planned as before (no rule key: their ids do not change)
    assert all("rule" not in t.params and t.params["threshold"] == 0.02
               for t in plain.tasks.values() if t.kind == "stop")


def test_a_setting_of_the_other_rule_is_a_located_usage_error() -> None:
    import pytest

    from cotrainctl.errors import UsageError

    with pytest.raises(UsageError, match=r"r\.yaml:6: sweep\.adaptive\.stop.*'error' does not "
                                         r"apply to rule 'bayesian'"):
        load_recipe_text(PROTECT % (", stop: {error: 0.1}", ""), "r.yaml")
    with pytest.raises(UsageError, match=r"'threshold' does not apply to rule 'sequential'"):
        load_recipe_text(PROTECT % (", stop: {rule: sequential, threshold: 0.1}", ""),
                         "r.yaml")
