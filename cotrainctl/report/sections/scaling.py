"""The Plateaus section (:mod:`cotrainctl.analysis.scaling`): plateau tests, equivalent data."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence

from cotrainctl.analysis.alpha import AlphaCell
from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.scaling import PlateauCurve, plateau_curves
from cotrainctl.analysis.stats import PLATEAU_MAX_RISE, plateau_verdict
from cotrainctl.analysis.table import Measure, Table
from cotrainctl.report import figures
from cotrainctl.report.section import FigureItem, Section
from cotrainctl.report.sections.common import (
    MAX_GROUP_FIGURES,
    eval_name,
    pooled_measure,
    sizes_text,
    slug,
)


def _support_text(curve: PlateauCurve, sizes: Sequence[int]) -> str:
    """``"200 (2), 200 (2)"``: the trials and seeds of the best α at each |D_S| tested."""
    by_size = dict(zip(curve.sim_demos, curve.best, strict=True))
    return ", ".join(f"{by_size[s].n_trials} ({by_size[s].n_seeds})" for s in sizes)


def multiplier_interval_text(interval: tuple[float, float] | None) -> str | None:
    """``[1.4, 3.2]``, ``[1.4, ∞)``, or None without an interval."""
    if interval is None or math.isnan(interval[0]):
        return None
    low, high = interval
    return f"[{low:.2f}, ∞)" if math.isinf(high) else f"[{low:.2f}, {high:.2f}]"


def plateau_tables(curves: Sequence[PlateauCurve]) -> tuple[Table, Table]:
    """The plateau-test table and the equivalent-target-data table."""
    plateau_rows = []
    for curve in curves:
        test = curve.test
        plateau_rows.append(
            [
                curve.config,
                eval_name(curve.real),
                curve.target_demos,
                ", ".join(str(s) for s in test.sizes)
                if test
                else ", ".join(map(str, curve.sim_demos)),
                _support_text(curve, test.sizes if test else curve.sim_demos),
                Measure(test.slope, test.slope_se) if test else None,
                test.p_value if test else None,
                plateau_verdict(test) if test else "needs ≥ 2 sizes",
            ]
        )
    equivalent_rows = []
    for curve in curves:
        cotrained_points = curve.best_cotrained or (None,) * len(curve.sim_demos)
        intervals = curve.equivalent_interval or (None,) * len(curve.sim_demos)
        for sim_demos, equivalent, cotrained, interval in zip(
            curve.sim_demos, curve.equivalent, cotrained_points, intervals, strict=True
        ):
            if equivalent is None:
                continue
            prefix = {"lower": "≥ ", "upper": "≤ "}.get(equivalent.bound, "")
            equivalent_rows.append(
                [
                    curve.config,
                    eval_name(curve.real),
                    curve.target_demos,
                    sim_demos,
                    pooled_measure(cotrained) if cotrained else equivalent.success,
                    equivalent.equivalent_target_demos,
                    f"{prefix}{equivalent.multiplier:.2f}",
                    multiplier_interval_text(interval),
                    equivalent.bound,
                ]
            )
    plateau = Table(
        name="plateaus",
        title="Plateau test: slope of best-α success vs log10 |D_S| over the largest sizes",
        columns=[
            "config",
            "eval",
            "|D_T|",
            "|D_S| tested",
            "trials (seeds) per |D_S|",
            "slope per decade ± SE",
            "p",
            "verdict",
        ],
        rows=plateau_rows,
        notes=[
            "Weighted least squares with weights 1/SE² (SE from (s+1)/(n+2) so no point has "
            "zero variance); p is the two-sided z-test of a zero slope.",
            "Verdict from the interval slope ± 2 SE: rising when it lies above 0, falling when "
            f"below 0, plateau when its upper end is below +{PLATEAU_MAX_RISE:g} success per "
            "decade of |D_S|, undecided otherwise (too few trials to tell a plateau from a rise).",
        ],
    )
    equivalent_table = Table(
        name="equivalent_target_data",
        title="Equivalent target data",
        columns=[
            "config",
            "eval",
            "|D_T|",
            "|D_S|",
            "best cotrained success",
            "equivalent |D_T| (target-only)",
            "multiplier ×",
            "95% interval",
            "bound",
        ],
        rows=equivalent_rows,
        notes=[
            "The target-only curve (α = 1, made non-decreasing) is interpolated linearly in "
            "log |D_T|. 'lower': the cotrained policy beats every target-only size, so the "
            "multiplier is at least the value shown.",
            "95% interval: parametric bootstrap (1,000 draws) redrawing every success count "
            "from its smoothed rate (s+1)/(n+2); an upper end of ∞ means the target-only curve "
            "does not reach far enough to bound the multiplier.",
        ],
    )
    return plateau, equivalent_table


def plateaus_section(results: SweepResults, cells: list[AlphaCell]) -> Section:
    """Best success vs |D_S| per |D_T| with a plateau test and the equivalent-data multiplier."""
    section = Section(
        id="plateaus",
        title="Plateaus and equivalent target data",
        text=[
            "Best-α success vs |D_S| for each |D_T| (the paper's Fig. 8), whether it has stopped "
            "growing over the largest sizes, and how many target demos a target-only policy "
            "would need to match the best cotrained policy."
        ],
    )
    curves = plateau_curves(cells, results.policies)
    if not curves:
        return section.lacking("no cotrained cells evaluated")
    single = defaultdict(list)
    for curve in curves:
        if len(curve.sim_demos) < 2:
            single[f"{curve.config} ({eval_name(curve.real)})"].append(curve.target_demos)
        elif len(curve.sim_demos) < 3:
            section.missing.append(
                f"{curve.config} ({eval_name(curve.real)}), |D_T|={curve.target_demos}: only 2 "
                "|D_S| values; the plateau test uses the 3 largest when there are more"
            )
    section.missing.extend(
        f"{group}: one |D_S| only for |D_T| ∈ {sizes_text(sizes)}, no curve to test"
        for group, sizes in single.items()
    )
    curves = [c for c in curves if len(c.sim_demos) >= 2]
    if not curves:
        return section
    plateau, equivalent = plateau_tables(curves)
    section.tables.extend([plateau, equivalent])
    groups: dict[tuple[str, bool], list[PlateauCurve]] = defaultdict(list)
    for curve in curves:
        groups[(curve.config, curve.real)].append(curve)
    for (config, real), members in list(groups.items())[:MAX_GROUP_FIGURES]:
        title = f"{config} ({eval_name(real)})"
        section.figures.append(
            FigureItem(
                name=f"plateaus_{slug(config)}_{eval_name(real)}",
                caption=f"Best-α success vs |D_S|: {title}",
                figure=figures.plateau_figure(members, title),
            )
        )
        if any(e is not None for c in members for e in c.equivalent):
            section.figures.append(
                FigureItem(
                    name=f"equivalent_{slug(config)}_{eval_name(real)}",
                    caption=f"Equivalent target data: {title}",
                    figure=figures.equivalent_data_figure(members, title),
                )
            )
        elif not members[0].target_only:
            section.missing.append(
                f"{title}: no target-only (α = 1) policies, needed for the equivalent-data multiplier"
            )
    return section
