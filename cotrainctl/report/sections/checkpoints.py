"""The Success per checkpoint section: each policy's success rate against its training steps,
from the evaluations that ran every checkpoint (``eval.checkpoints: all``, ``prune: none``)."""

from __future__ import annotations

import math

from cotrainctl.analysis.alpha import config_label
from cotrainctl.analysis.results import PolicyResult, SweepResults
from cotrainctl.analysis.table import Table
from cotrainctl.report.section import FigureItem, Section
from cotrainctl.report.sections.common import eval_name

#: at most this many evaluations get rows and a curve (``cotrainctl results`` has them all)
MAX_CURVES = 12


def _steps(policy: PolicyResult) -> list[tuple[int, int, int]]:
    """(step, successes, trials) of every numbered checkpoint the evaluation ran, in order."""
    rows = []
    for name, entry in policy.per_checkpoint.items():
        if str(name).isdigit() and int(entry.get("n", 0)) > 0:
            rows.append((int(name), int(entry["successes"]), int(entry["n"])))
    return sorted(rows)


def _label(policy: PolicyResult) -> str:
    alpha = policy.alpha
    seed = policy.train_params.get("seed", policy.seed)
    return (f"{config_label(policy)} α={alpha} |D_T|={policy.target_demos} "
            f"|D_S|={policy.sim_demos if policy.sim_demos is not None else '-'} seed {seed} "
            f"({eval_name(policy.real)})")


def checkpoint_success_section(results: SweepResults) -> Section:
    """Success ± SE at every evaluated checkpoint of every policy, as a table and curves."""
    section = Section(
        id="checkpoint-success",
        title="Success per checkpoint",
        text=["Success rate ± SE (sqrt(p(1-p)/n)) at every checkpoint an evaluation ran, "
              "against the training step: how far training got, and whether the chosen "
              "checkpoint is the last one."],
    )
    curves = [(p, _steps(p)) for p in {p.eval_id: p for p in results.policies}.values()]
    curves = [(p, rows) for p, rows in curves if len(rows) >= 2]
    if not curves:
        return section.lacking("no evaluation ran two or more checkpoints (eval.checkpoints: "
                               "all with prune: none evaluates every one)")
    shown = curves[:MAX_CURVES]
    if len(curves) > len(shown):
        section.text.append(f"The first {len(shown)} of {len(curves)} such evaluations; "
                            "`cotrainctl results` has every checkpoint of every one.")
    table_rows = []
    for policy, rows in shown:
        for step, successes, n in rows:
            rate = successes / n
            table_rows.append([_label(policy), step, f"{successes}/{n}", f"{rate:.3f}",
                               f"{math.sqrt(rate * (1 - rate) / n):.3f}",
                               "★" if str(step) == str(policy.best_checkpoint) else ""])
    section.tables.append(Table(
        name="checkpoint_success", title="Success per checkpoint",
        columns=["policy", "step", "successes", "rate", "SE", "chosen"], rows=table_rows,
        notes=["★: the checkpoint the evaluation chose."]))
    from cotrainctl.report import figures

    figure = figures.new_figure(width=5.2, height=3.4)
    axis = figure.subplots()
    for policy, rows in shown:
        steps = [r[0] for r in rows]
        rates = [r[1] / r[2] for r in rows]
        errors = [math.sqrt(p * (1 - p) / r[2]) for p, r in zip(rates, rows, strict=True)]
        axis.errorbar(steps, rates, yerr=errors, marker="o", capsize=3, label=_label(policy))
    axis.set_xlabel("training step")
    axis.set_ylabel("success rate")
    axis.set_ylim(-0.02, 1.02)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=6, loc="lower right")
    section.figures.append(FigureItem(name="checkpoint_success",
                                      caption="Success rate ± SE against training steps",
                                      figure=figure))
    return section
