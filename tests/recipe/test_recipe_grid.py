"""Grid expansion: cartesian axes, zipped groups, conditionals, natural α."""

from __future__ import annotations

from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe_text

RECIPE = """\
name: g
datasets:
  target: {demos: [10, 50]}
  sim: {env: sim, demos: [100, 400]}
sweep:
  alpha: [natural, 0.1, 1]
  only_if:
    - {axis: alpha, value: 0.1, when: {target_demos: [10]}}
  zip:
    - {policy.strategy: [mmd, adversarial], policy.loss_weight: [0.01, 0.5]}
"""


def cells_of(text: str):  # type: ignore[no-untyped-def]
    loaded = load_recipe_text(text, "g.yaml")
    return expand(loaded.recipe, loaded.source)


def test_cartesian_zip_and_condition() -> None:
    cells = cells_of(RECIPE)
    # 2 |D_T| × 2 |D_S| × 3 α × 2 zipped, minus α=0.1 at |D_T|=50 (2 × 2 cells)
    assert len(cells) == 2 * 2 * 3 * 2 - 4
    pairs = {(c.policy.strategy, c.policy.loss_weight) for c in cells}
    assert pairs == {("mmd", 0.01), ("adversarial", 0.5)}
    assert not [c for c in cells if c.alpha_label == "0.1" and c.datasets.target.demos == 50]


def test_natural_alpha_resolves_per_cell() -> None:
    cells = [c for c in cells_of(RECIPE) if c.alpha_label == "natural"]
    for cell in cells:
        n_t, n_s = cell.datasets.target.demos, cell.datasets.sim.demos
        assert cell.alpha_value == n_t / (n_t + n_s)
        assert cell.natural_alpha == cell.alpha_value
    assert {round(c.alpha_value, 6) for c in cells} == {round(10 / 110, 6), round(10 / 410, 6),
                                                        round(50 / 150, 6), round(50 / 450, 6)}


def test_expansion_order_is_stable() -> None:
    first = [c.axes for c in cells_of(RECIPE)]
    second = [c.axes for c in cells_of(RECIPE)]
    assert first == second


def test_dotted_shift_axis() -> None:
    text = """\
name: s
datasets:
  target: {demos: 50}
  sim: {env: sim, demos: 2000}
sweep:
  alpha: [0.5]
  datasets.sim.shifts.color_mean: [0, 0.05, 0.2, 0.5]
"""
    cells = cells_of(text)
    assert [c.datasets.sim.shifts["color_mean"] for c in cells] == [0, 0.05, 0.2, 0.5]


def test_alpha_search_replaces_the_alpha_grid() -> None:
    from cotrainctl.plan.builder import build_plan
    from cotrainctl.recipe.loader import load_recipe_text

    text = """\
name: search
datasets:
  target: {demos: [10, 50]}
  sim: {env: sim, demos: 400}
sweep:
  alpha: {search: optuna, trials: 6, seed: 3}
"""
    loaded = load_recipe_text(text, "s.yaml")
    cells = expand(loaded.recipe, loaded.source)
    assert [c.alpha_label for c in cells] == ["optuna", "optuna"]
    plan = build_plan(loaded.recipe, cells)
    searches = [t for t in plan.tasks.values() if t.kind == "alpha_search"]
    assert len(searches) == 2
    assert {t.params["trials"] for t in searches} == {6}
    # the search's trials are train tasks of the plan, with α read from an ask task
    assert all(set(t.inputs) >= {"prev"} for t in searches)
    trains = [t for t in plan.tasks.values() if t.kind == "train"]
    assert trains and all("alpha_from" in t.params or t.params["alpha"] in (0.0, 1.0)
                          for t in trains)
