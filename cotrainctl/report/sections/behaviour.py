"""The Behaviour curves section (:mod:`cotrainctl.analysis.behaviour`)."""

from __future__ import annotations

import numpy as np

from cotrainctl.analysis.alpha import config_label
from cotrainctl.analysis.results import PolicyResult, SweepResults
from cotrainctl.analysis.table import Table
from cotrainctl.report import figures
from cotrainctl.report.section import FigureItem, Section
from cotrainctl.report.sections.common import MAX_BEHAVIOUR_POLICIES


def _eval_env(policy: PolicyResult) -> str:
    return str(policy.coords.eval_env or policy.eval_params.get("env") or "")


def _draw_order(policy: PolicyResult) -> tuple[object, ...]:
    cotrained = not (policy.is_target_only or policy.is_sim_only)
    group = 0 if cotrained and policy.alpha_label == "natural" else (1 if cotrained else 2)
    env = _eval_env(policy)
    return (group, policy.alpha, policy.target_demos or 0, policy.sim_demos or 0,
            env != "target", env, config_label(policy), policy.seed, policy.eval_id)


def drawn_policies(results: SweepResults) -> list[PolicyResult]:
    """The evaluations whose rollout curves the section draws, at most
    ``MAX_BEHAVIOUR_POLICIES``: natural-α cotrained policies first (the paper's Fig. 10 policy
    is one, |D_T| = 50, |D_S| = 2000: α ≈ 0, yet its rollouts follow D_T), then the other
    cotrained ones, then the α = 0 and α = 1 baselines; within each, smallest α first, then
    |D_T|, |D_S| and the environment (target first)."""
    with_curves = [p for p in results.policies if p.behaviour_curves]
    return sorted(with_curves, key=_draw_order)[:MAX_BEHAVIOUR_POLICIES]


def behaviour_series(results: SweepResults) -> dict[str, list[np.ndarray]]:
    """Dataset curves first, then the :func:`drawn_policies`, one series per evaluation
    (named by its environment when they differ, by its seed when seeds do)."""
    series = {label: list(c) for label, c in results.dataset_behaviour.items() if len(c)}
    drawn = drawn_policies(results)
    several_envs = len({_eval_env(p) for p in drawn}) > 1
    several_seeds = len({p.seed for p in drawn}) > 1
    for policy in drawn:
        label = (
            f"policy |D_T|={policy.target_demos} |D_S|={policy.sim_demos} "
            f"α={policy.alpha_label} {config_label(policy)}"
            + (f" seed {policy.seed}" if several_seeds else "")
            + (f" in {_eval_env(policy)}" if several_envs else "")
        )
        unique, n = label, 1
        while unique in series:
            n += 1
            unique = f"{label} ({n})"
        series[unique] = list(policy.behaviour_curves)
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
