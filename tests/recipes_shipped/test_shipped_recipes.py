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
    # 1 |D_T| × 3 |D_S| × 3 α × 2 seeds less α = 1 at |D_S| 100 and 400 (one target-only
    # policy per seed); one training each (every α of a cell normalizes over both datasets);
    # 4 sim shards (400 / 100) + 1 target shard + 2 test shards; 5 views
    "quickstart.yaml": (14, {"train": 14, "eval": 14, "dataset": 5, "datagen": 7}),
    # the quickstart with the workspace normalizer: α = 1 once (it needs no sim data), the
    # cotrained α per cell; the quickstart's datasets
    "quickstart_workspace.yaml": (9, {"train": 7, "eval": 7, "dataset": 5, "datagen": 7}),
    # the quickstart with ACT; ACT beside diffusion (class as a sweep axis) at α ∈ {0.5, 1}
    "quickstart_act.yaml": (9, {"train": 9, "eval": 9, "dataset": 5, "datagen": 7}),
    "quickstart_act_vs_diffusion.yaml": (4, {"train": 4, "eval": 4, "dataset": 3,
                                             "datagen": 4}),
    # α search: the α = 0 / 1 baselines + 4 asked trials in 2 batches of 2, one summary
    "quickstart_alpha_search.yaml": (1, {"train": 6, "eval": 6, "alpha_ask": 2,
                                         "alpha_search": 1, "dataset": 3, "datagen": 5}),
    # the pixel version: 1 |D_T| × 1 |D_S| × 3 α × 2 seeds
    "quickstart_pixels.yaml": (6, {"train": 6, "eval": 6, "dataset": 3, "datagen": 6}),
    # 3 |D_T| × 3 |D_S| × 2 cotrained α × 2 seeds, α = 1 once per |D_T| and seed (beside
    # |D_S| = 25), and target-only arms at |D_T| = 16 and 32; 8 target shards of 4, 4 sim
    # shards of 100, 2 test shards
    "cpu_scaling.yaml": (46, {"train": 46, "eval": 46, "dataset": 9, "datagen": 14}),
    # 3 |D_S| × 2 seeds × 3 α: a rung and the last training per cotrained α, one training of
    # the α = 1 baseline, 1 select per family, 3 evaluation rounds per α and 2 stop gates per
    # family (docs/adaptive.md); its twin is the plain grid
    "quickstart_adaptive.yaml": (18, {"train": 30, "select": 6, "eval": 54, "stop": 12,
                                      "dataset": 5, "datagen": 7}),
    "quickstart_adaptive_full.yaml": (18, {"train": 18, "eval": 18, "dataset": 5,
                                           "datagen": 7}),
    # 2 |D_T| × 2 |D_S| × 5 cotrained α × 2 seeds + α = 1 once per |D_T| and seed; 2 target
    # shards of 4, 4 sim shards of 100, 2 test shards
    "cpu_alpha_full.yaml": (44, {"train": 44, "eval": 44, "dataset": 5, "datagen": 8}),
    # its adaptive twin: 8 families of 4 ranked α, a rung and a last training each (32 + 32),
    # the protected natural α (8) and α = 1 (4) one training each; 3 evaluation rounds per α
    # (44 × 3), a select per family and 2 stop gates per family
    "cpu_alpha_adaptive.yaml": (44, {"train": 76, "select": 8, "eval": 132, "stop": 16,
                                     "dataset": 5, "datagen": 8}),
    # one target-only policy on sim planner demos (4 shards + 1 test shard), evaluated in sim
    "checks/state_learning.yaml": (1, {"train": 1, "eval": 1, "dataset": 2, "datagen": 5}),
    "checks/state_learning_workspace.yaml": (1, {"train": 1, "eval": 1, "dataset": 2,
                                                 "datagen": 5}),
    "checks/pixel_learning.yaml": (1, {"train": 1, "eval": 1, "dataset": 2, "datagen": 5}),
    "checks/pixel_ablation.yaml": (5, {"train": 5, "eval": 5, "dataset": 2, "datagen": 5}),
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
    # 2 × 4 × 6 α (sim-sim's, 0.1 included) = 48 cells, one training each; 48 finetunes
    # (α = 0 and cotrained cells), each evaluated
    "paper/finetuning.yaml": (48, {"train": 48, "finetune": 48, "eval": 96, "dataset": 7,
                                   "datagen": 42}),
    # the real-world one: 2 |D_R| × 2 |D_S| × 5 α = 20 cells, 20 finetunes; operator-judged
    # (no eval tasks); imported target + test
    "paper/real_world_finetuning.yaml": (20, {"train": 20, "finetune": 20, "import": 2,
                                              "dataset": 5, "datagen": 40}),
    # 19 sim datasets (the level-1 baseline, 5 graded shifts × 3 levels, the mixed-object
    # dataset, 2 gap removals) × 5 α; zero levels are the baseline itself (canonical shifts).
    # Every dataset has a visual shift (the baseline's r), so all 19 × 40 shards are rendered
    # from the states of 9 planned generators (plain sim, 3 com, 3 goal, mixed, target physics)
    "paper/distribution_shifts.yaml": (95, {"train": 95, "eval": 95, "dataset": 21,
                                            "render": 19 * 40, "datagen": 9 * 40 + 2}),
    # 4 sim settings (as it is, no visual gap, no physics gap, neither) × 2 strategies × 2 × 2
    # × 3 α; 2 planned sim generators × 40 shards + target + test; the two without a visual
    # gap rendered from them (2 × 40)
    "paper/one_hot.yaml": (96, {"train": 96, "eval": 96, "dataset": 11, "datagen": 82,
                                "render": 80}),
    # 3 α × (CFG at 5 guidance weights + vanilla): 3 CFG trainings, 3 vanilla ones
    "paper/cfg.yaml": (18, {"train": 6, "eval": 18, "dataset": 3, "datagen": 42}),
    # (vanilla + 5 MMD λ + 5 adversarial λ) × 2 α
    "paper/alternative_losses.yaml": (22, {"train": 22, "eval": 22, "dataset": 3,
                                           "datagen": 42}),
    # Table II's 4 policies (probed; the first is Fig. 12's, kNN-attributed) + Fig. 10's, each
    # evaluated in target and in sim; 40 sim shards + target + test; views 10 and 50 of the
    # target data, 500 and 2000 of the sim data, the test set
    "paper/analysis.yaml": (10, {"train": 5, "eval": 10, "probe": 4, "knn": 1, "dataset": 5,
                                 "datagen": 42}),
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
    rows = {repr(sorted(c.coords.sim_shifts.items())): c.coords.sim_shifts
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
    arms = [c.coords for c in plan.cells if c.coords.target_demos in (300, 600)]
    assert [(a.target_demos, a.sim_demos, a.alpha) for a in arms] == [
        (300, 2000, 1.0), (600, 2000, 1.0)]


def _cell(coords: dict) -> tuple:
    return (coords.target_demos, coords.sim_demos, round(coords.alpha, 4))


def test_analysis_plans_table_ii_and_the_behaviour_figure_policies() -> None:
    plan = _plan("paper/analysis.yaml")
    assert all(c.coords.strategy == "vanilla" and not c.coords.sim_shifts
               for c in plan.cells)
    # Table II's (|D_T|, |D_S|, α); its 5e-3 is the natural ratio 10 / 2010, rounded
    probed = {_cell(c.coords) for c in plan.cells if "probe" in c.tasks}
    assert probed == {(50, 500, 0.75), (50, 2000, 0.75), (10, 500, 0.75), (10, 2000, 0.005)}
    low = next(c.coords for c in plan.cells if _cell(c.coords) == (10, 2000, 0.005))
    assert low.alpha_label == "natural" and f"{low.alpha:.0e}" == "5e-03"
    # Fig. 12's kNN policy
    assert {_cell(c.coords) for c in plan.cells if "knn" in c.tasks} == {(50, 500, 0.75)}
    # Fig. 10's policy, natural α (50 / 2050 = 0.024), rolled out in target and in sim
    fig_10 = [c.coords for c in plan.cells if _cell(c.coords) == (50, 2000, 0.0244)]
    assert [c.alpha_label for c in fig_10] == ["natural", "natural"]
    assert sorted(c.eval_env for c in fig_10) == ["sim", "target"]
    # every policy is sim_sim_scaling's: same training, same task
    scaling = _plan("paper/sim_sim_scaling.yaml").tasks
    assert all(c.tasks["train"] in scaling for c in plan.cells)


def test_one_hot_has_the_dataset_without_either_gap() -> None:
    plan = _plan("paper/one_hot.yaml")
    settings = Counter(repr(sorted(c.coords.sim_shifts.items())) for c in plan.cells)
    neither = repr(sorted({"physics": "target", "visual": "target"}.items()))
    assert settings[neither] == 2 * 2 * 2 * 3  # both strategies, every |D_T|, |D_S| and α
    assert {c.coords.strategy for c in plan.cells
            if repr(sorted(c.coords.sim_shifts.items())) == neither} == {"vanilla", "one_hot"}
    assert len(settings) == 4


def test_cfg_has_a_vanilla_arm_at_every_alpha() -> None:
    plan = _plan("paper/cfg.yaml")
    vanilla = [c.coords for c in plan.cells if c.coords.strategy == "vanilla"]
    assert sorted(c.alpha_label for c in vanilla) == ["0.25", "0.5", "natural"]
    assert all(c.cfg_weight is None for c in vanilla)
    weights = {c.coords.cfg_weight for c in plan.cells if c.coords.strategy == "cfg"}
    assert weights == {0, 0.25, 0.5, 1, 2}
    scaling = _plan("paper/sim_sim_scaling.yaml").tasks
    assert all(c.tasks["train"] in scaling for c in plan.cells
               if c.coords.strategy == "vanilla")


def test_finetuning_alpha_grid_has_sim_sim_alpha_0_1() -> None:
    plan = _plan("paper/finetuning.yaml")
    labels = {c.coords.alpha_label for c in plan.cells}
    assert labels == {"0", "natural", "0.1", "0.25", "0.5", "0.75"}
    assert all("finetune" in c.tasks for c in plan.cells if c.coords.alpha_label == "0.1")
    scaling = _plan("paper/sim_sim_scaling.yaml").tasks
    assert all(c.tasks["train"] in scaling for c in plan.cells)


def test_real_world_finetuning_grid() -> None:
    plan = _plan("paper/real_world_finetuning.yaml")
    grid = {(c.coords.target_demos, c.coords.sim_demos, c.coords.alpha_label)
            for c in plan.cells}
    assert grid == {(t, s, a) for t in (10, 50) for s in (500, 2000)
                    for a in ("0", "natural", "0.25", "0.5", "0.75")}
    assert all("finetune" in c.tasks for c in plan.cells)
    variants = Counter(c.coords.finetune_variant for c in plan.cells)
    assert variants == {"sim_only": 4, "cotrain": 16}
    finetunes = [t for t in plan.tasks.values() if t.kind == "finetune"]
    assert {t.params["lr"] for t in finetunes} == {1.0e-5}  # the real-world lr ÷ 10
    # pretrained and cotrained policies are real_world_cotraining's
    cotraining = _plan("paper/real_world_cotraining.yaml").tasks
    assert all(c.tasks["train"] in cotraining for c in plan.cells)


def test_shift_alpha_grid_reaches_0_75() -> None:
    plan = _plan("paper/distribution_shifts.yaml")
    labels = Counter(c.coords.alpha_label for c in plan.cells)
    assert labels == {a: 19 for a in ("natural", "0.1", "0.25", "0.5", "0.75")}


def test_paper_recipes_train_and_evaluate_on_gpus() -> None:
    for name in (n for n in EXPECTED if n.startswith("paper/")):
        plan = _plan(name)
        devices = {(t.kind, t.params["device"]) for t in plan.tasks.values()
                   if t.kind in ("train", "finetune", "eval")}
        assert devices and all(device == "cuda" for _, device in devices), (name, devices)


def test_the_quickstart_is_the_cpu_studys_row_task_for_task():
    """Run in one store, the CPU-scale study reuses every task of the quickstart: its
    |D_T| = 4 row over both seeds, with one target-only policy per seed in both."""
    def plan(name: str):
        loaded = load_recipe(RECIPES / name)
        return build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))

    quickstart, study = plan("quickstart.yaml"), plan("cpu_scaling.yaml")
    assert set(quickstart.tasks) < set(study.tasks)
    row = {t for c in study.cells if c.coords.target_demos == 4 for t in c.tasks.values()}
    assert {t for c in quickstart.cells for t in c.tasks.values()} == row


def test_the_wide_alpha_twins_share_the_cpu_studys_policies_and_their_baselines():
    """cpu_alpha_full's natural, 0.5 and 1 trainings are the CPU-scale study's; its adaptive
    twin's natural α and α = 1 trainings (never ranked) are the full grid's."""
    def plan(name: str):
        loaded = load_recipe(RECIPES / name)
        return build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))

    study, full, adaptive = (plan(n) for n in ("cpu_scaling.yaml", "cpu_alpha_full.yaml",
                                                "cpu_alpha_adaptive.yaml"))

    def trainings(p, labels):
        return {c.tasks["train"] for c in p.cells if c.coords.alpha_label in labels}

    old = {"natural", "0.5", "1"}
    assert trainings(full, old) <= set(study.tasks)
    assert not trainings(full, {"0.1", "0.25", "0.75"}) & set(study.tasks)
    assert trainings(adaptive, {"natural", "1"}) == trainings(full, {"natural", "1"})
    assert not trainings(adaptive, {"0.1", "0.25", "0.5", "0.75"}) & set(full.tasks)
