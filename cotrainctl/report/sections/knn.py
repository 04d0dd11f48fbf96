"""The kNN attribution section (:mod:`cotrainctl.analysis.knn`)."""

from __future__ import annotations

import numpy as np

from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.table import Table
from cotrainctl.report import figures
from cotrainctl.report.section import FigureItem, Section
from cotrainctl.report.sections.common import (
    MAX_KNN_PANELS,
    policy_name,
)


def knn_section(results: SweepResults) -> Section:
    """Share of D_T neighbours of each predicted chunk, as the paper's arrow plot (Fig. 12)."""
    section = Section(
        id="knn",
        title="kNN attribution",
        text=[
            "For every predicted action chunk of a rollout, the share of its k nearest training "
            "examples (distance ‖A₁−A₂‖ + τ‖g(O₁)−g(O₂)‖) that come from D_T (red) vs D_S (blue)."
        ],
    )
    if not results.knn:
        return section.lacking("no kNN attributions (add knn to the recipe's `analysis:` block)")
    section.tables.append(
        Table(
            name="knn",
            title="kNN attribution",
            columns=["policy", "rollout env", "k", "τ", "chunks", "mean D_T share"],
            rows=[
                [
                    policy_name(results, r.policy_id),
                    r.env,
                    r.k,
                    r.tau,
                    len(r.target_share),
                    float(np.mean(r.target_share)) if len(r.target_share) else None,
                ]
                for r in results.knn
            ],
        )
    )
    drawn = [r for r in results.knn if len(r.target_share)][:MAX_KNN_PANELS]
    if drawn:
        section.figures.append(
            FigureItem(
                name="knn", caption="kNN attribution arrow plot", figure=figures.knn_figure(drawn)
            )
        )
    if len(results.knn) > MAX_KNN_PANELS:
        section.missing.append(f"{len(results.knn) - MAX_KNN_PANELS} more rollouts not drawn")
    return section
