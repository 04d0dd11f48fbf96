"""Every recipe in recipes/ validates and plans the paper's grid (dry run, no store)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from cotrainctl.plan.builder import build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe

RECIPES = Path(__file__).resolve().parents[2] / "recipes"

# recipe → (cells, task counts by kind); each line says where the number comes from
EXPECTED: dict[str, tuple[int, dict[str, int]]] = {
    # 1 |D_T| × 3 |D_S| × 3 α, one training each (every α of a cell normalizes over both
    # datasets); 4 sim shards (400 / 100) + 1 target shard + 2 test shards; 5 views
    "quickstart.yaml": (9, {"train": 9, "eval": 9, "dataset": 5, "datagen": 7}),
    # the pixel version: 2 |D_T| × 1 |D_S| × 3 α
    # the quickstart with ACT; ACT beside diffusion (class as a sweep axis) at α ∈ {0.5, 1}
    "quickstart_act.yaml": (9, {"train": 9, "eval": 9, "dataset": 5, "datagen": 7}),
    "quickstart_act_vs_diffusion.yaml": (4, {"train": 4, "eval": 4, "dataset": 3,
                                             "datagen": 4}),
    # α search: the α = 0 / 1 baselines + 4 asked trials in 2 batches of 2, one summary
    "quickstart_alpha_search.yaml": (1, {"train": 6, "eval": 6, "alpha_ask": 2,
                                         "alpha_search": 1, "dataset": 3, "datagen": 5}),
    "quickstart_pixels.yaml": (6, {"train": 6, "eval": 6, "dataset": 4, "datagen": 8}),
    # 3 |D_S| × 2 seeds × 3 α: a rung and the last training per cotrained α, one training of
    # the α = 1 baseline, 1 select per family, 3 evaluation rounds per α and 2 stop gates per
    # family (docs/adaptive.md); its twin is the plain grid
    "quickstart_adaptive.yaml": (18, {"train": 30, "select": 6, "eval": 54, "stop": 12,
                                      "dataset": 5, "datagen": 7}),
    "quickstart_adaptive_full.yaml": (18, {"train": 18, "eval": 18, "dataset": 5,
                                           "datagen": 7}),
    # one target-only policy on sim planner demos (4 shards + 1 test shard), evaluated in sim
    "checks/state_learning.yaml": (1, {"train": 1, "eval": 1, "dataset": 2, "datagen": 5}),
    "checks/pixel_learning.yaml": (1, {"train": 1, "eval": 1, "dataset": 2, "datagen": 5}),
    # 3 |D_T| × 5 |D_S| × 6 α + 13 cells with α = 0.1 = 103 cells, one training each (the
    # baselines too: one normalizer per cell), + 2 target-only arms (|D_T| = 300, 600 at α = 1,
    # |D_S| = 2000) for the equivalent-data multiplier. Datasets: 80 sim shards (4000 / 50) +
    # 12 target shards (600 / 50) + 1 test shard; 11 views.
    "paper/sim_sim_scaling.yaml": (105, {"train": 105, "eval": 105, "dataset": 11,
                                          "datagen": 93}),
    # 3 |D_R| × 2 |D_S| × 6 α = 36 cells, one training each;
    # real data imported (target + test), evaluated by operators (no eval tasks)
    "paper/real_world_cotraining.yaml": (36, {"train": 36, "import": 2, "dataset": 6,
                                              "datagen": 40}),
    # 2 × 4 × 5 α = 40 cells, one training each; 40 finetunes (α = 0 and cotrained cells)
    "paper/finetuning.yaml": (40, {"train": 40, "finetune": 40, "eval": 80, "dataset": 7,
                                   "datagen": 42}),
    # 19 sim datasets (the level-1 baseline, 5 graded shifts × 3 levels, the mixed-object
    # dataset, 2 gap removals) × 4 α; zero levels are the baseline itself (canonical shifts).
    # Every dataset has a visual shift (the baseline's r), so all 19 × 40 shards are rendered
    # from the states of 9 planned generators (plain sim, 3 com, 3 goal, mixed, target physics)
    "paper/distribution_shifts.yaml": (76, {"train": 76, "eval": 76, "dataset": 21,
                                            "render": 19 * 40, "datagen": 9 * 40 + 2}),
    # 3 sim settings (as it is, no visual gap, no physics gap) × 2 strategies × 2 × 2 × 3 α;
    # 2 planned sim generators × 40 shards + target + test; no visual gap rendered (40)
    "paper/one_hot.yaml": (72, {"train": 72, "eval": 72, "dataset": 9, "datagen": 82,
                                "render": 40}),
    # 3 α trainings, each evaluated at 5 guidance weights
    "paper/cfg.yaml": (15, {"train": 3, "eval": 15, "dataset": 3, "datagen": 42}),
    # (vanilla + 5 MMD λ + 5 adversarial λ) × 2 α
    "paper/alternative_losses.yaml": (22, {"train": 22, "eval": 22, "dataset": 3,
                                           "datagen": 42}),
    # Table II's 4 configurations ({vanilla, one-hot} × {sim, no visual gap}) at Fig. 12's
    # cell (50, 500, α = 0.75), each evaluated in target and in sim, probed and kNN-attributed;
    # 10 planned sim shards + target + test; the no-visual-gap sim rendered from them (10)
    "paper/analysis.yaml": (8, {"train": 4, "eval": 8, "probe": 4, "knn": 4, "dataset": 4,
                                "datagen": 12, "render": 10}),
}


def test_every_shipped_recipe_is_listed() -> None:
    shipped = {str(p.relative_to(RECIPES)) for p in RECIPES.rglob("*.yaml")}
    assert shipped == set(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_recipe_plans_paper_grid(name: str) -> None:
    loaded = load_recipe(RECIPES / name)
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    cells, counts = EXPECTED[name]
    assert len(plan.cells) == cells
    assert dict(Counter(t.kind for t in plan.tasks.values())) == counts


def test_header_comment_says_what_it_reproduces() -> None:
    for name in EXPECTED:
        head = (RECIPES / name).read_text().splitlines()[0]
        assert head.startswith("# "), name
    for name in (n for n in EXPECTED if n.startswith("paper/")):
        text = (RECIPES / name).read_text()
        assert "# Reproduces:" in text and "# Cost:" in text, name


def _plan(name: str):
    loaded = load_recipe(RECIPES / name)
    return build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))


def test_shift_rows_share_the_level_one_baseline_and_vary_one_factor() -> None:
    from cotrainctl.analysis.comparisons import level_one_deviations

    plan = _plan("paper/distribution_shifts.yaml")
    rows = {repr(sorted(c.coords["sim_shifts"].items())): c.coords["sim_shifts"]
            for c in plan.cells}
    deviations = [level_one_deviations(shifts) for shifts in rows.values()]
    assert sum(not d for d in deviations) == 1  # one baseline, listed once
    assert all(len(d) <= 1 for d in deviations)
    varied = sorted({next(iter(d)) for d in deviations if d})
    assert varied == ["camera_yaw", "color_mean", "color_randomization", "com_y_offset",
                      "goal_y_offset", "object", "physics", "visual"]
    assert {"object": "mixed"} in deviations


def test_target_only_arms_extend_the_multiplier_curve() -> None:
    plan = _plan("paper/sim_sim_scaling.yaml")
    arms = [c.coords for c in plan.cells if c.coords["target_demos"] in (300, 600)]
    assert [(a["target_demos"], a["sim_demos"], a["alpha"]) for a in arms] == [
        (300, 2000, 1.0), (600, 2000, 1.0)]
