"""The sections of :mod:`cotrainctl.analysis.comparisons`: finetuning, shifts, ablations, real vs
sim evaluations and α searches against the grid."""

from __future__ import annotations

from collections.abc import Sequence

from cotrainctl.analysis.alpha import AlphaCell
from cotrainctl.analysis.comparisons import (
    Comparison,
    SweepCurve,
    cfg_curves,
    finetune_comparison,
    loss_comparison,
    loss_weight_curves,
    onehot_comparison,
    real_vs_sim_pairs,
    search_comparisons,
    shift_curves,
)
from cotrainctl.analysis.results import AlphaSearchTrial, SweepResults
from cotrainctl.analysis.stats import standard_error
from cotrainctl.analysis.table import Measure, Table
from cotrainctl.report import figures
from cotrainctl.report.section import FigureItem, Section
from cotrainctl.report.sections.common import (
    MAX_GROUP_FIGURES,
    SE_NOTE,
    TIE_NOTE,
    best_alpha_text,
    eval_name,
    measure,
)


def comparison_table(comparison: Comparison, name: str) -> Table:
    """One row per cell, one column per arm: best-α success ± SE (α in the markers)."""
    rows = []
    for (real, target, sim), arms in comparison.cells.items():
        values = [
            measure(arms.get(arm), f"(α={arms[arm].alpha_label})") if arm in arms else None
            for arm in comparison.arms
        ]
        rows.append([eval_name(real), target, sim, *values])
    return Table(
        name=name,
        title=comparison.title,
        columns=["eval", "|D_T|", "|D_S|", *comparison.arms],
        rows=rows,
        notes=["Each entry is the best α of that configuration in the cell. " + SE_NOTE],
    )


def _comparison_parts(section: Section, comparison: Comparison, name: str, needs: str) -> None:
    if comparison.empty:
        section.missing.append(f"{comparison.title}: {needs}")
        return
    section.tables.append(comparison_table(comparison, name))
    section.figures.append(
        FigureItem(
            name=name, caption=comparison.title, figure=figures.comparison_figure(comparison)
        )
    )


def _sweep_curve_parts(
    section: Section, curves: Sequence[SweepCurve], name: str, title: str, level: str,
    caption: str, xlabel: str, figure_title: str, *, log_x: bool = False,
) -> bool:
    """A table and a figure of success vs a swept setting; False (nothing added) without curves.

    ``title`` and ``level`` (the setting's column) head the table, ``caption`` the figure; ``xlabel`` and
    ``figure_title`` label the plot.
    """
    if not curves:
        return False
    section.tables.append(sweep_curve_table(curves, name, title, level))
    section.figures.append(
        FigureItem(
            name=name,
            caption=caption,
            figure=figures.sweep_curves_figure(curves, xlabel, figure_title, log_x=log_x),
        )
    )
    return True


def finetune_section(results: SweepResults) -> Section:
    """Sim-only pretrain + finetune vs cotrain vs cotrain + finetune."""
    section = Section(
        id="finetuning",
        title="Finetuning comparison",
        text=[
            "Sim-only pretraining followed by finetuning on the target data, against cotraining "
            "and against cotraining followed by finetuning, in each cell."
        ],
    )
    _comparison_parts(
        section,
        finetune_comparison(results.policies),
        "finetuning",
        "needs finetuned policies (a `finetune:` stage) next to cotrained ones",
    )
    return section


def _level_text(level: object) -> str:
    return f"{level:g}" if isinstance(level, float) else str(level)


def sweep_curve_table(curves: Sequence[SweepCurve], name: str, title: str, level: str) -> Table:
    """One row per (series, cell, level): best α, success ± SE and the plain baseline."""
    rows = []
    for curve in curves:
        real, target, sim = curve.cell
        for value, point in zip(curve.levels, curve.points, strict=True):
            rows.append(
                [
                    curve.name,
                    _level_text(value),
                    eval_name(real),
                    target,
                    sim,
                    point.alpha_label,
                    measure(point),
                    measure(curve.baseline),
                ]
            )
    return Table(
        name=name,
        title=title,
        columns=[
            "series",
            level,
            "eval",
            "|D_T|",
            "|D_S|",
            "best α",
            "success",
            "vanilla baseline",
        ],
        rows=rows,
        notes=[SE_NOTE],
    )


def shifts_section(results: SweepResults) -> Section:
    """Best-mixture success per distribution shift and level, with the no-gap variants."""
    section = Section(
        id="shifts",
        title="Distribution shifts",
        text=[
            "Best-mixture success for sim data generated with one shift at a time (colour mean, "
            "colour randomization, camera, centre of mass, goal, object) and for the no-gap "
            "variants; grey bars are the baseline of the same cell: the policies at level 1 of "
            "every shift where the sweep has them (the paper's design, every row varying one "
            "factor from there), else the unshifted policies."
        ],
    )
    curves = shift_curves(results.policies)
    if not curves:
        return section.lacking("no policies trained on shifted sim data or gap variants")
    section.tables.append(sweep_curve_table(curves, "shifts", "Distribution shifts", "level"))
    section.figures.append(
        FigureItem(
            name="shifts", caption="Distribution shifts", figure=figures.shifts_figure(curves)
        )
    )
    if all(curve.baseline is None for curve in curves):
        section.missing.append(
            "no baseline vanilla policies in the shifted cells (level 1 of "
            "every shift, or unshifted)"
        )
    return section


def ablations_section(results: SweepResults) -> Section:
    """One-hot vs vanilla, CFG success vs w, vanilla vs MMD vs adversarial."""
    section = Section(
        id="ablations",
        title="Ablations",
        text=[
            "Domain conditioning and domain-invariance losses against vanilla cotraining, each at "
            "its best α (and best λ for MMD and adversarial)."
        ],
    )
    _comparison_parts(
        section,
        onehot_comparison(results.policies),
        "onehot_vs_vanilla",
        "needs one-hot (`strategy: one_hot`) and vanilla policies in the same cells",
    )
    if not _sweep_curve_parts(
        section, cfg_curves(results.policies), "cfg", "CFG success vs w", "w",
        "CFG success vs guidance weight w", "guidance weight w", "CFG",
    ):
        section.missing.append("CFG: no `strategy: cfg` policies")
    _comparison_parts(
        section,
        loss_comparison(results.policies),
        "losses",
        "needs MMD or adversarial policies next to vanilla ones",
    )
    _sweep_curve_parts(
        section, loss_weight_curves(results.policies), "loss_weights", "Success vs λ", "λ",
        "MMD / adversarial success vs λ", "λ", "MMD / adversarial", log_x=True,
    )
    return section


def real_vs_sim_section(results: SweepResults) -> Section:
    """Real-world evaluations next to simulated ones of the same configuration, sizes and α."""
    section = Section(
        id="real-vs-sim",
        title="Real vs sim evaluations",
        text=[
            "Real-world (operator-judged) evaluations appear in every table above with eval = "
            "real; here they are set against simulated evaluations of the same policy setup."
        ],
    )
    real = [p for p in results.policies if p.real]
    if not real:
        return section.lacking("no real-world evaluations recorded")
    pairs = real_vs_sim_pairs(results.policies)
    if not pairs:
        return section.lacking(
            f"{len(real)} real-world evaluations, none with a simulated evaluation of the same "
            "configuration, sizes and α"
        )
    section.tables.append(
        Table(
            name="real_vs_sim",
            title="Real vs sim",
            columns=["config", "|D_T|", "|D_S|", "α", "sim success", "real success"],
            rows=[
                [
                    p.label,
                    p.target_demos,
                    p.sim_demos,
                    p.alpha_label,
                    measure(p.sim),
                    measure(p.real),
                ]
                for p in pairs
            ],
            notes=[SE_NOTE],
        )
    )
    section.figures.append(
        FigureItem(
            name="real_vs_sim",
            caption="Real vs sim success",
            figure=figures.real_vs_sim_figure(pairs),
        )
    )
    return section


def _search_measure(trial: AlphaSearchTrial | None) -> Measure | None:
    """A search trial's objective, with SE and trials where the trial recorded them."""
    if trial is None:
        return None
    if not trial.n_trials:
        return Measure(trial.objective)
    successes = int(round(trial.objective * trial.n_trials))
    se = standard_error(min(max(successes, 0), trial.n_trials), trial.n_trials)
    return Measure(trial.objective, se, n_trials=trial.n_trials, n_seeds=1)


def alpha_search_section(results: SweepResults, cells: list[AlphaCell]) -> Section:
    """Optuna α searches and how close their optimum is to the grid optimum."""
    section = Section(
        id="alpha-search",
        title="α search",
        text=[
            "Cells whose α was searched with Optuna instead of (or besides) a grid: the searched "
            "optimum against the grid optimum of the same cell where both exist."
        ],
    )
    if not results.alpha_searches:
        return section.lacking("no Optuna α searches (recipe `alpha: {search: optuna}`)")
    comparisons = search_comparisons(results.alpha_searches, cells)
    rows = []
    for comparison in comparisons:
        search, grid, best = comparison.search, comparison.grid, comparison.search.best
        rows.append(
            [
                search.target_demos,
                search.sim_demos,
                len(search.trials),
                best.alpha if best else None,
                _search_measure(best),
                best_alpha_text(grid) if grid else None,
                measure(grid.best) if grid else None,
                comparison.alpha_gap,
                comparison.success_gap,
            ]
        )
        if grid is None:
            section.missing.append(
                f"|D_T|={search.target_demos}, |D_S|={search.sim_demos}: no α grid to compare with"
            )
    section.tables.append(
        Table(
            name="alpha_search",
            title="α search vs grid",
            columns=[
                "|D_T|",
                "|D_S|",
                "trials",
                "search best α",
                "search best",
                "grid best α",
                "grid best",
                "|Δα|",
                "Δ success",
            ],
            rows=rows,
            notes=[
                "grid best α follows the tie rule of the best-α table: " + TIE_NOTE,
                "search best is the searched trial with the highest objective (Optuna's optimum); "
                "its (n=…) is the trials of that α.",
            ],
        )
    )
    drawable = [c for c in comparisons if c.search.trials][:MAX_GROUP_FIGURES]
    if drawable:
        section.figures.append(
            FigureItem(
                name="alpha_search",
                caption="α search trials vs grid",
                figure=figures.alpha_search_figure(drawable),
            )
        )
    return section
