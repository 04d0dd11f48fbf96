"""The report's Compute section: what the sweep spent, and what an adaptive sweep left out.

Hours per kind come from the attempts' durations (``SweepResults.compute``, every task of the
sweep); a task whose ``device`` param is ``cuda`` counts as GPU-hours, any other as CPU-hours
(one core per task: a lower bound for tasks that asked for several). For a sweep with
``sweep.adaptive`` (docs/adaptive.md) it adds the training steps and evaluation trials not
run against the full grid (every α trained to ``train.steps`` and evaluated with every trial),
the policies pruned at a rung and the evaluations stopped early, and which stopped ones could
change a conclusion: an α whose posterior probability of beating its cell's best was above
1 % when it stopped.
"""

from __future__ import annotations

from cotrainctl.analysis.adaptive import CHANGE_P, ComputeSummary, compute_summary
from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.table import Table
from cotrainctl.report.section import Section

SECTION_ID = "compute"
#: rows listed of the pruned and stopped tables (all are in their CSVs)
MAX_ROWS = 40


def compute_section(results: SweepResults) -> Section:
    """Hours per kind; steps and trials saved; conclusions that stopped work could change."""
    section = Section(
        id=SECTION_ID,
        title="Compute",
        text=["Attempt hours per task kind (tasks on a CUDA device as GPU-hours, others as "
              "CPU-hours, one core each), and for an adaptive sweep the training steps and "
              "evaluation trials it did not run against the full grid (every α trained to the "
              "end and evaluated with every trial)."],
    )
    if not results.compute:
        return section.lacking("no tasks recorded for this sweep")
    summary = compute_summary(results.compute)
    section.tables.append(_hours_table(summary))
    if not summary.adaptive:
        return section
    section.tables.append(_saved_table(summary))
    section.text.append(
        f"{len(summary.pruned)} of {summary.policies} policies stopped training at a rung "
        f"(successive halving on the offline signal; never evaluated) and "
        f"{len(summary.stopped)} evaluations stopped before their cap (Bayesian or sequential stopping). "
        + (f"**{len(summary.could_change)} stopped evaluations had a posterior probability "
           f"above {CHANGE_P:.0%} of beating their cell's best**: running their trials could "
           "change that cell's best α." if summary.could_change else
           f"No stopped evaluation had a posterior probability above {CHANGE_P:.0%} of "
           "beating its cell's best.")
        + " A policy pruned at a rung has no success rate: its probability of being the best "
          "is not known from trials, only that its offline signal ranked below the promoted α.")
    if summary.pruned:
        section.tables.append(Table(
            name="compute_pruned", title="Policies pruned at a rung",
            columns=["policy", "trained steps", "reason"],
            rows=[list(p) for p in summary.pruned[:MAX_ROWS]], display=True,
            notes=[f"{len(summary.pruned)} in all"] if len(summary.pruned) > MAX_ROWS else []))
    if summary.stopped:
        section.tables.append(Table(
            name="compute_stopped", title="Evaluations stopped before the cap",
            columns=["evaluation", "after trials", "P(beats the cell's best)"],
            rows=[[label, n, round(p, 4)] for label, n, p in summary.stopped[:MAX_ROWS]],
            display=True,
            notes=["P: the exact Beta-posterior probability that this α's success rate "
                   "exceeds the cell's best α's when it stopped (the best α itself: the "
                   "strongest other α's probability of beating it)."]))
    return section


def _hours_table(summary: ComputeSummary) -> Table:
    rows = [[k.kind, k.tasks, round(k.cpu_hours, 3), round(k.gpu_hours, 3)]
            for k in summary.kinds]
    rows.append(["all", sum(k.tasks for k in summary.kinds),
                 round(sum(k.cpu_hours for k in summary.kinds), 3),
                 round(sum(k.gpu_hours for k in summary.kinds), 3)])
    return Table(name="compute_hours", title="Hours per kind (attempt durations)",
                 columns=["kind", "tasks", "CPU-hours", "GPU-hours"], rows=rows, display=True)


def _saved_table(summary: ComputeSummary) -> Table:
    def ratio(full: int, run: int) -> str:
        return f"{full / run:.2f}×" if run else "—"

    return Table(
        name="compute_saved", title="Adaptive selection and stopping against the full grid",
        columns=["work", "full grid", "run", "not run", "full / run"],
        rows=[["training steps", summary.steps_full, summary.steps_run,
               summary.steps_full - summary.steps_run,
               ratio(summary.steps_full, summary.steps_run)],
              ["evaluation trials", summary.trials_full, summary.trials_run,
               summary.trials_full - summary.trials_run,
               ratio(summary.trials_full, summary.trials_run)]],
        display=True,
        notes=["full grid: every α of every cell trained to train.steps and evaluated with "
               "eval.trials per checkpoint; the gates' own tasks take seconds."])
