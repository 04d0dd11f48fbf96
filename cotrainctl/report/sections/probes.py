"""The Binary probes section (:mod:`cotrainctl.analysis.probes`)."""

from __future__ import annotations

from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.table import Table
from cotrainctl.report import figures
from cotrainctl.report.section import FigureItem, Section
from cotrainctl.report.sections.common import policy_name


def probes_section(results: SweepResults) -> Section:
    """Held-out accuracy of sim-vs-target probes per policy and location (the paper's Table II)."""
    section = Section(
        id="probes",
        title="Binary probes",
        text=[
            "Logistic-regression probes classifying sim vs target from the observation embedding "
            "and from the U-Net's final activation; held-out accuracy (chance is 0.5)."
        ],
    )
    if not results.probes:
        return section.lacking("no probe results (add probes to the recipe's `analysis:` block)")
    names = {p.policy_id: policy_name(results, p.policy_id) for p in results.probes}
    section.tables.append(
        Table(
            name="probes",
            title="Probe accuracy",
            columns=["policy", "location", "accuracy", "train", "test"],
            rows=[
                [names[p.policy_id], p.location, p.accuracy, p.n_train, p.n_test]
                for p in results.probes
            ],
        )
    )
    section.figures.append(
        FigureItem(
            name="probes",
            caption="Binary probe accuracy",
            figure=figures.probes_figure(results.probes, names),
        )
    )
    return section
