"""The Power laws section: joint power-law fits of the sweep, with bootstrap intervals."""

from __future__ import annotations

import math
from collections.abc import Sequence

from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.scaling import METRICS, power_law_summary
from cotrainctl.analysis.table import Table
from cotrainctl.report import figures
from cotrainctl.report.section import FigureItem, Section


def _ci(interval: tuple[float, float]) -> str:
    low, high = interval
    return "—" if math.isnan(low) else f"[{low:.3f}, {high:.3f}]"


def power_laws_section(
    results: SweepResults, n_bootstrap: int = 1000, metrics: Sequence[str] = METRICS,
    all_checkpoints: bool = False,
) -> Section:
    """Target test loss and action MSE vs |D_S| (log–log) and the joint fit L = c·|D_S|^a·|D_T|^b."""
    section = Section(
        id="power-laws",
        title="Power laws",
        text=[
            "Least squares on log L = log c + a·log|D_S| + b·log|D_T| for the target test loss and "
            "action MSE of plain cotrained policies (natural α where present, as in the paper), "
            "R² in log space and 95% bootstrap intervals of the exponents. The points are "
            + ("every checkpoint of each policy, as the paper fits them (the bootstrap "
               "resamples policies, so one policy's checkpoints do not count as independent)."
               if all_checkpoints else
               "each policy's chosen checkpoint (`report.power_law_points: all_checkpoints` "
               "fits every checkpoint, as the paper does).")
        ],
    )
    summaries = [
        power_law_summary(results.policies, m, n_bootstrap=n_bootstrap,
                          all_checkpoints=all_checkpoints)
        for m in metrics
    ]
    fit_rows, line_rows = [], []
    for summary in summaries:
        metric = summary.points.metric
        if not len(summary.points.values):
            section.missing.append(f"{metric}: no values recorded for plain cotrained policies")
            continue
        if summary.joint is None:
            section.missing.append(f"{metric}: {summary.problem}")
        else:
            fit = summary.joint
            fit_rows.append(
                [
                    metric,
                    fit.n_points,
                    summary.points.selection,
                    fit.a,
                    _ci(fit.a_ci),
                    fit.b,
                    _ci(fit.b_ci),
                    fit.c,
                    fit.r2,
                ]
            )
        for size, line in sorted(summary.lines.items()):
            line_rows.append([metric, size, line.slope, line.r2])
    if fit_rows:
        section.tables.append(
            Table(
                name="power_laws",
                title="Joint power-law fits L = c·|D_S|^a·|D_T|^b",
                columns=[
                    "metric",
                    "points",
                    "selection",
                    "a (|D_S|)",
                    "a 95% CI",
                    "b (|D_T|)",
                    "b 95% CI",
                    "c",
                    "R²",
                ],
                rows=fit_rows,
            )
        )
    if line_rows:
        section.tables.append(
            Table(
                name="power_law_lines",
                title="Per-|D_T| fits L = c·|D_S|^slope",
                columns=["metric", "|D_T|", "slope", "R²"],
                rows=line_rows,
            )
        )
    drawable = [s for s in summaries if len(s.points.values)]
    if drawable:
        section.figures.append(
            FigureItem(
                name="power_laws",
                caption="Power laws (log–log)",
                figure=figures.power_law_figure(drawable),
            )
        )
    return section
