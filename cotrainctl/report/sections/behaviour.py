"""The Behaviour curves section (:mod:`cotrainctl.analysis.behaviour`)."""

from __future__ import annotations

import numpy as np

from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.table import Table
from cotrainctl.report import figures
from cotrainctl.report.section import FigureItem, Section
from cotrainctl.report.sections.common import (
    MAX_BEHAVIOUR_POLICIES,
    policy_name,
)


def behaviour_series(results: SweepResults) -> dict[str, list[np.ndarray]]:
    """Dataset curves first, then up to a few policies with rollout curves."""
    series = {label: list(c) for label, c in results.dataset_behaviour.items() if len(c)}
    with_curves = [p for p in results.policies if p.behaviour_curves][:MAX_BEHAVIOUR_POLICIES]
    for policy in with_curves:
        series[f"policy {policy_name(results, policy.policy_id)}"] = list(policy.behaviour_curves)
    return series


def behaviour_section(results: SweepResults) -> Section:
    """Mean normalized slider error over time for D_T, D_S and rollouts (the paper's Fig. 10)."""
    section = Section(
        id="behaviour",
        title="Behaviour curves",
        text=[
            "Mean normalized slider error over time for the target demos, the sim demos and the "
            "policies' rollouts; a trial that ended keeps its last value."
        ],
    )
    series = behaviour_series(results)
    with_curves = sum(1 for p in results.policies if p.behaviour_curves)
    if with_curves > MAX_BEHAVIOUR_POLICIES:
        section.missing.append(
            f"{with_curves - MAX_BEHAVIOUR_POLICIES} more policies with rollout curves not drawn"
        )
    if not results.dataset_behaviour:
        section.missing.append("no dataset behaviour curves (D_T, D_S demos)")
    if not any(p.behaviour_curves for p in results.policies):
        section.missing.append("no rollout behaviour curves recorded by the evaluations")
    if not series:
        return section
    from cotrainctl.analysis.behaviour import mean_behaviour_curve

    rows = []
    for label, curves in series.items():
        summary = mean_behaviour_curve(curves)
        rows.append(
            [
                label,
                summary.count,
                len(summary.mean),
                float(summary.mean[0]),
                float(summary.mean[-1]),
            ]
        )
    section.tables.append(
        Table(
            name="behaviour",
            title="Behaviour curves",
            columns=["series", "curves", "steps", "mean error at start", "mean error at end"],
            rows=rows,
        )
    )
    section.figures.append(
        FigureItem(
            name="behaviour",
            caption="Mean normalized slider error",
            figure=figures.behaviour_figure(series, hz=results.behaviour_hz),
        )
    )
    return section
