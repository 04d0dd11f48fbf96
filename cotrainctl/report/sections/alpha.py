"""The Best α and α curves sections (:mod:`cotrainctl.analysis.alpha`)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence

from cotrainctl.analysis.alpha import AlphaCell
from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.table import Table
from cotrainctl.report import figures
from cotrainctl.report.section import FigureItem, Section
from cotrainctl.report.sections.common import (
    MAX_GROUP_FIGURES,
    NO_SIGNAL_NOTE,
    SE_NOTE,
    TIE_NOTE,
    alpha_columns,
    baseline_measure,
    best_alpha_text,
    eval_name,
    measure,
    sizes_text,
    slug,
)


def _alpha_row(cell: AlphaCell, columns: list[str]) -> list[object]:
    by_label = {point.alpha_label: point for point in cell.points}
    best = cell.ranked_best
    values: list[object] = []
    for label in columns:
        point = by_label.get(label)
        markers = ("★" if best is not None and point is best else "") + (
            "■" if point is not None and point.natural else ""
        )
        values.append(measure(point, markers) if point else None)
    natural = cell.natural
    target = cell.target_only
    sim = cell.sim_only
    return [
        cell.config,
        eval_name(cell.real),
        cell.target_demos,
        cell.sim_demos,
        natural.alpha if natural else cell.target_demos / (cell.target_demos + cell.sim_demos),
        *values,
        best_alpha_text(cell),
        baseline_measure(target),
        baseline_measure(sim),
        cell.improvement if cell.rankable else None,
    ]


def alpha_points_table(cells: Sequence[AlphaCell]) -> Table:
    """Every (configuration, cell, α) point in long format, written as CSV only."""
    rows = [
        [
            cell.config,
            eval_name(cell.real),
            cell.target_demos,
            cell.sim_demos,
            point.alpha_label,
            point.alpha,
            point.pooled.n_success,
            point.pooled.n_trials,
            point.pooled.n_seeds,
            point.success,
            point.se,
            point is cell.ranked_best,
            point.natural,
        ]
        for cell in cells
        for point in cell.points
    ]
    return Table(
        name="alpha_points",
        title="Success per (configuration, |D_T|, |D_S|, α)",
        columns=[
            "config",
            "eval",
            "target_demos",
            "sim_demos",
            "alpha_label",
            "alpha",
            "n_success",
            "n_trials",
            "n_seeds",
            "success_rate",
            "se",
            "is_best",
            "is_natural",
        ],
        rows=rows,
        display=False,
    )


def best_alpha_table(cells: Sequence[AlphaCell]) -> Table:
    """The best-α table: success ± SE per α, ★ best, ■ natural, baselines, improvement."""
    columns = alpha_columns(cells)
    notes = [
        "★ best α of the cell; ■ natural α = |D_T|/(|D_T|+|D_S|). " + SE_NOTE,
        TIE_NOTE,
        "Improvement × = best cotrained success (0 < α < 1) / target-only success (α = 1).",
        "Baselines come from the same configuration, else from vanilla policies.",
    ]
    if not all(cell.rankable for cell in cells):
        notes.append(NO_SIGNAL_NOTE)
    return Table(
        name="best_alpha",
        title="Best α per (|D_T|, |D_S|)",
        columns=[
            "config",
            "eval",
            "|D_T|",
            "|D_S|",
            "natural α",
            *[f"α={c}" if c != "natural" else "α=natural" for c in columns],
            "best α",
            "target-only",
            "sim-only",
            "improvement ×",
        ],
        rows=[_alpha_row(cell, columns) for cell in cells],
        notes=notes,
    )


def _missing_baselines(cells: Sequence[AlphaCell]) -> list[str]:
    """One line per (configuration, eval, baseline) listing the |D_T| or |D_S| without it."""
    lacking: dict[tuple[str, str], list[int]] = defaultdict(list)
    for cell in cells:
        group = f"{cell.config} ({eval_name(cell.real)})"
        if cell.target_only is None:
            lacking[(group, "target")].append(cell.target_demos)
        if cell.sim_only is None:
            lacking[(group, "sim")].append(cell.sim_demos)
    return [
        f"{group}: no target-only (α = 1) policy for |D_T| ∈ {sizes_text(sizes)}"
        if kind == "target"
        else f"{group}: no sim-only (α = 0) policy for |D_S| ∈ {sizes_text(sizes)}"
        for (group, kind), sizes in lacking.items()
    ]


def best_alpha_section(
    results: SweepResults, cells: list[AlphaCell], every_cell: list[AlphaCell]
) -> Section:
    """Best α per cell with natural-α marker, baselines and improvement factor."""
    section = Section(
        id="best-alpha",
        title="Best α",
        text=[
            "For every (configuration, |D_T|, |D_S|) cell: the success rate of each mixing ratio α "
            "(the probability that a training sample comes from the target data), the best α, "
            "the target-only (α = 1) and sim-only (α = 0) baselines, and how many times better "
            "the best cotrained policy is than target-only. Configurations with finetuning, "
            "shifts, gap variants or strategy weights are compared in their own sections; every "
            "cell of every configuration is in `alpha_points.csv`."
        ],
    )
    if every_cell:
        section.tables.append(alpha_points_table(every_cell))
    if not cells:
        section.missing.append("no evaluated policy with both |D_T| > 0 and |D_S| > 0")
        return section
    section.tables.append(best_alpha_table(cells))
    section.missing.extend(_missing_baselines(cells))
    return section


def _grouped(cells: Sequence[AlphaCell]) -> dict[tuple[str, bool], list[AlphaCell]]:
    groups: dict[tuple[str, bool], list[AlphaCell]] = defaultdict(list)
    for cell in cells:
        groups[(cell.config, cell.real)].append(cell)
    return groups


def alpha_curves_section(cells: list[AlphaCell]) -> Section:
    """Success vs α, one panel per |D_T| and one line per |D_S| (the paper's Figs. 3 and 6)."""
    section = Section(
        id="alpha-curves",
        title="α curves",
        text=[
            "Success vs α per |D_S|, one panel per |D_T|; ★ marks the optimum where it beats the "
            "runner-up by more than 2 × the SE of the difference (none on a line whose best α "
            "is a tie within SE or where every α reached the same success), ■ the natural ratio, "
            "bars are ± SE."
        ],
    )
    groups = {k: v for k, v in _grouped(cells).items() if any(len(c.points) >= 2 for c in v)}
    groups = dict(sorted(groups.items(), key=lambda item: (-len(item[1]), item[0])))
    if not groups:
        section.missing.append("no cell with two or more α values evaluated")
    for index, ((config, real), members) in enumerate(groups.items()):
        if index >= MAX_GROUP_FIGURES:
            section.missing.append(
                f"{len(groups) - MAX_GROUP_FIGURES} more configurations not drawn"
            )
            break
        title = f"{config} ({eval_name(real)})"
        section.figures.append(
            FigureItem(
                name=f"alpha_curves_{slug(config)}_{eval_name(real)}",
                caption=f"Success vs α: {title}",
                figure=figures.alpha_curves_figure(members, title),
            )
        )
    return section
