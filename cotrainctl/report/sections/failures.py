"""The Failure reasons section: failed trials per reason and cell."""

from __future__ import annotations

from collections import defaultdict

from cotrainctl.analysis.alpha import config_label
from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.table import Table
from cotrainctl.report.section import Section
from cotrainctl.report.sections.common import eval_name


def failures_section(results: SweepResults) -> Section:
    """Failure reasons per (configuration, |D_T|, |D_S|) cell, summed over α and seeds."""
    section = Section(
        id="failures",
        title="Failure reasons",
        text=[
            "Failed trials per reason (timeout, missed goal, slider off the table, …) in each "
            "cell, summed over its α values and seeds."
        ],
    )
    with_reasons = [p for p in results.policies if p.failure_reasons]
    if not with_reasons:
        return section.lacking("no failure reasons recorded")
    reasons = sorted({r for p in with_reasons for r in p.failure_reasons})
    totals: dict[tuple, list[int]] = {}
    seeds: dict[tuple, set[str]] = defaultdict(set)
    for policy in {p.eval_id: p for p in with_reasons}.values():
        key = (config_label(policy), eval_name(policy.real), policy.target_demos, policy.sim_demos)
        row = totals.setdefault(key, [0, 0] + [0] * len(reasons))
        row[0] += policy.n_trials
        row[1] += policy.n_success
        seeds[key].add(policy.policy_id)
        for index, reason in enumerate(reasons):
            row[2 + index] += policy.failure_reasons.get(reason, 0)
    ordered = sorted(
        totals.items(),
        key=lambda i: (i[0][0] != "vanilla", i[0][0], i[0][1], i[0][2] or 0, i[0][3] or 0),
    )
    section.tables.append(
        Table(
            name="failures",
            title="Failure reasons",
            columns=[
                "config",
                "eval",
                "|D_T|",
                "|D_S|",
                "trials",
                "seeds",
                "successes",
                *reasons,
            ],
            rows=[[*key, counts[0], len(seeds[key]), *counts[1:]] for key, counts in ordered],
            notes=["seeds: the training runs (policies) whose trials are summed in the row."],
        )
    )
    return section
