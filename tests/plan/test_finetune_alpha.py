"""``finetune.cotrain_alpha``: finetune only the named α's cotrained policy (and α = 0)."""

from __future__ import annotations

import pytest

from cotrainctl.errors import RecipeError
from cotrainctl.plan.builder import build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe_text

RECIPE = """
name: ft
policy: {{preset: tiny}}
train: {{steps: 10, batch_size: 4}}
finetune: {{steps: 5{extra}}}
datasets:
  target: {{env: target, demos: {target}, shard_size: 10}}
  sim: {{env: sim, demos: 20, shard_size: 10}}
  test: {{demos: 2}}
sweep:
  alpha: [0, natural, 0.25, 0.5]
{sweep}eval: {{trials: 2}}
"""


def finetuned_alphas(extra: str = "", target: str = "10", sweep: str = "") -> list[tuple]:
    loaded = load_recipe_text(RECIPE.format(extra=extra, target=target, sweep=sweep))
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    return sorted((c.coords.target_demos, c.coords.alpha_label)
                  for c in plan.cells if "finetune" in c.tasks)


def test_every_cotrained_alpha_is_finetuned_by_default() -> None:
    assert finetuned_alphas() == [(10, "0"), (10, "0.25"), (10, "0.5"), (10, "natural")]


def test_cotrain_alpha_names_the_one_finetuned() -> None:
    assert finetuned_alphas(", cotrain_alpha: 0.5") == [(10, "0"), (10, "0.5")]
    assert finetuned_alphas(", cotrain_alpha: natural") == [(10, "0"), (10, "natural")]


def test_cotrain_alpha_per_cell_through_zip_rows() -> None:
    rows = ("  zip:\n    - - {target_demos: 10, finetune.cotrain_alpha: 0.25}\n"
            "      - {target_demos: 20, finetune.cotrain_alpha: 0.5}\n")
    assert finetuned_alphas(sweep=rows) == [(10, "0"), (10, "0.25"), (20, "0"), (20, "0.5")]


def test_cotrain_alpha_out_of_range_names_the_line() -> None:
    with pytest.raises(RecipeError, match=r"<recipe>:5: finetune.cotrain_alpha.*\(0, 1\)"):
        finetuned_alphas(", cotrain_alpha: 1.0")
