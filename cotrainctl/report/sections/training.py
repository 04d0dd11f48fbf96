"""The report's Training section: training and test loss against step, per cell and α.

Every evaluated policy's training task records ``train_loss`` (the mean loss over the last
``log_every`` steps) and, at each checkpoint, ``test_loss`` (the denoising loss on held-out
target data). This section draws them as small multiples, one panel per (|D_T|, |D_S|) cell of
a configuration and one colour per α, with the checkpoint the evaluation chose marked, and
tabulates where each training ended.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from cotrainctl.analysis.alpha import config_label
from cotrainctl.analysis.results import PolicyResult, SweepResults
from cotrainctl.analysis.table import Table
from cotrainctl.report import figures
from cotrainctl.report.section import FigureItem, Section

SECTION_ID = "training"
#: panels (cells) per figure; a configuration with more cells gets several figures
MAX_PANELS = 12
PANEL_COLUMNS = 4
#: figures drawn at most (all curves are in ``training_curves.csv`` either way)
MAX_FIGURES = 8
CHOSEN_MARKER = "*"
NO_TRAIN_LOSS = "no train_loss recorded"


@dataclass
class TrainingRun:
    """One policy's training curves and the checkpoint its evaluation chose."""

    policy: PolicyResult
    config: str

    @property
    def cell(self) -> tuple[int, int]:
        return (self.policy.target_demos or 0, self.policy.sim_demos or 0)

    @property
    def chosen(self) -> int | None:
        return self.policy.best_checkpoint


def training_runs(results: SweepResults) -> list[TrainingRun]:
    """One run per trained policy (a policy evaluated twice counts once; the simulated
    evaluation's chosen checkpoint wins over a real-world one's)."""
    runs: dict[str, TrainingRun] = {}
    for policy in sorted(results.policies, key=lambda p: p.real):
        if policy.policy_id not in runs:
            # the eval's cfg weight does not change how the policy was trained
            runs[policy.policy_id] = TrainingRun(policy, config_label(policy, ("cfg_weight",)))
    return list(runs.values())


def _alpha_colours(runs: Sequence[TrainingRun]) -> dict[str, tuple]:
    """One colour per α label, in α order (``natural``, whose α differs per cell, at its
    smallest)."""
    lowest: dict[str, float] = {}
    for run in runs:
        label = run.policy.alpha_label
        lowest[label] = min(lowest.get(label, math.inf), run.policy.alpha)
    labels = sorted(lowest, key=lambda label: (lowest[label], label))
    cmap = colormaps["viridis"]
    span = max(len(labels) - 1, 1)
    return {label: cmap(0.9 * i / span) for i, label in enumerate(labels)}


def _chosen_value(curve: dict[int, float], step: int | None) -> tuple[int, float] | None:
    """The curve's point at the chosen step, else at the nearest recorded step."""
    if step is None or not curve:
        return None
    nearest = min(curve, key=lambda s: (abs(s - step), s))
    return nearest, curve[nearest]


def training_figure(cells: Sequence[tuple[tuple[int, int], list[TrainingRun]]],
                    title: str) -> Figure:
    """Small multiples: one panel per cell, solid training loss and dashed test loss per α, ★ at
    the chosen checkpoint (on the test loss, else on the training loss)."""
    columns = min(PANEL_COLUMNS, len(cells))
    rows = math.ceil(len(cells) / columns)
    figure = figures.new_figure(columns=columns, rows=rows, width=3.6, height=2.9)
    axes = figure.subplots(rows, columns, squeeze=False)
    colours = _alpha_colours([run for _, runs in cells for run in runs])
    positive = True
    for index, ((target, sim), runs) in enumerate(cells):
        axis = axes[index // columns][index % columns]
        axis.set_title(f"|D_T|={target} |D_S|={sim}", fontsize=9)
        axis.set_xlabel("step", fontsize=8)
        axis.tick_params(labelsize=7)
        for run in sorted(runs, key=lambda r: (r.policy.alpha, r.policy.seed)):
            colour = colours[run.policy.alpha_label]
            train, test = run.policy.train_loss_curve, run.policy.test_loss_curve
            if train:
                steps = sorted(train)
                axis.plot(steps, [train[s] for s in steps], color=colour, lw=1.1)
            if test:
                steps = sorted(test)
                axis.plot(steps, [test[s] for s in steps], color=colour, lw=1.1, ls="--",
                          marker="o", ms=2.5)
            point = _chosen_value(test or train, run.chosen)
            if point is not None:
                axis.plot(*point, CHOSEN_MARKER, color=colour, ms=11, mec="black", mew=0.6,
                          zorder=5)
            positive &= all(v > 0 for v in [*train.values(), *test.values()])
        axis.grid(alpha=0.3)
    if positive:
        for index in range(len(cells)):
            axes[index // columns][index % columns].set_yscale("log")
    for index in range(len(cells), rows * columns):
        axes[index // columns][index % columns].set_visible(False)
    axes[0][0].set_ylabel("loss", fontsize=8)
    handles = [Line2D([], [], color=c, lw=2, label=f"α={label}") for label, c in colours.items()]
    handles += [Line2D([], [], color="black", lw=1.1, label="train loss"),
                Line2D([], [], color="black", lw=1.1, ls="--", marker="o", ms=3,
                       label="test loss"),
                Line2D([], [], color="white", marker=CHOSEN_MARKER, mfc="grey", mec="black",
                       ms=10, label="chosen checkpoint")]
    figure.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 6),
                  fontsize=8, frameon=False)
    figure.suptitle(title, fontsize=10)
    return figure


def _curves_table(runs: Sequence[TrainingRun]) -> Table:
    """Every recorded point of every curve in long format (CSV only)."""
    rows = []
    for run in runs:
        p = run.policy
        for metric, curve in (("train_loss", p.train_loss_curve), ("test_loss", p.test_loss_curve)):
            for step in sorted(curve):
                rows.append([run.config, p.target_demos, p.sim_demos, p.alpha_label, p.alpha,
                             p.seed, p.policy_id, metric, step, curve[step], step == run.chosen])
    return Table(
        name="training_curves",
        title="Training and test loss per step",
        columns=["config", "target_demos", "sim_demos", "alpha_label", "alpha", "seed",
                 "policy_id", "metric", "step", "value", "is_chosen_checkpoint"],
        rows=rows,
        display=False,
    )


def _last(curve: dict[int, float]) -> float | None:
    return curve[max(curve)] if curve else None


def _summary_table(runs: Sequence[TrainingRun]) -> Table:
    """Per policy: the last training loss, the chosen checkpoint's test loss and the lowest."""
    rows = []
    for run in sorted(runs, key=lambda r: (r.config, r.cell, r.policy.alpha, r.policy.seed)):
        p = run.policy
        test = p.test_loss_curve
        lowest = min(test, key=lambda s: (test[s], s)) if test else None
        chosen = test.get(run.chosen) if run.chosen is not None else None
        rows.append([
            run.config, p.target_demos, p.sim_demos, p.alpha_label, p.seed,
            max(p.train_loss_curve) if p.train_loss_curve else None,
            _last(p.train_loss_curve), run.chosen, chosen,
            test[lowest] if lowest is not None else None, lowest,
        ])
    return Table(
        name="training_summary",
        title="Where each training ended",
        columns=["config", "|D_T|", "|D_S|", "α", "seed", "last step", "last train loss",
                 "chosen checkpoint", "test loss (chosen)", "lowest test loss", "at step"],
        rows=rows,
        notes=["train loss: mean over the last log_every steps; test loss: denoising loss on "
               "the held-out target data at each checkpoint; chosen checkpoint: the one the "
               "evaluation picked (highest success)."],
        display=False,
    )


def _grouped(runs: Sequence[TrainingRun]) -> dict[str, list[tuple[tuple[int, int], list]]]:
    """Configuration → its cells in (|D_T|, |D_S|) order, each with its runs."""
    by_config: dict[str, dict[tuple[int, int], list[TrainingRun]]] = defaultdict(
        lambda: defaultdict(list))
    for run in runs:
        by_config[run.config][run.cell].append(run)
    return {config: sorted(cells.items()) for config, cells in
            sorted(by_config.items(), key=lambda item: (item[0] != "vanilla", item[0]))}


def _slug(text: str) -> str:
    cleaned = "".join(ch if ch.isascii() and ch.isalnum() else "_" for ch in text.lower())
    return "_".join(part for part in cleaned.split("_") if part) or "x"


def training_section(results: SweepResults) -> Section:
    """Training and test loss against step for every evaluated policy, grouped by cell."""
    section = Section(
        id=SECTION_ID,
        title="Training",
        text=["Training loss (solid) and held-out target test loss (dashed, one point per "
              "checkpoint) against the optimizer step, one panel per (|D_T|, |D_S|) cell of a "
              "configuration and one colour per α; ★ marks the checkpoint the evaluation chose. "
              "Every point is in `training_curves.csv`; where each training ended (last "
              "training loss, the chosen checkpoint's test loss and the lowest) is in "
              "`training_summary.csv`."],
    )
    runs = training_runs(results)
    if not runs:
        return section.lacking("no evaluated policy yet, so no training curves to draw")
    with_curves = [r for r in runs if r.policy.train_loss_curve or r.policy.test_loss_curve]
    lacking = [r for r in runs if not r.policy.train_loss_curve]
    if not with_curves:
        return section.lacking(f"none of the {len(runs)} evaluated policies has training metrics "
                               "(train_loss, test_loss) in the store")
    if lacking:
        section.missing.append(f"{len(lacking)} of {len(runs)} policies: {NO_TRAIN_LOSS}")
    section.tables.append(_summary_table(with_curves))
    section.tables.append(_curves_table(with_curves))
    drawn = 0
    for config, cells in _grouped(with_curves).items():
        for start in range(0, len(cells), MAX_PANELS):
            if drawn >= MAX_FIGURES:
                return section.lacking("more configurations than figures drawn; every curve is "
                                       "in training_curves.csv")
            part = cells[start:start + MAX_PANELS]
            suffix = f" ({start // MAX_PANELS + 1})" if len(cells) > MAX_PANELS else ""
            section.figures.append(FigureItem(
                name=f"training_{_slug(config)}" + (f"_{start // MAX_PANELS + 1}" if suffix
                                                     else ""),
                caption=f"Training and test loss vs step: {config}{suffix}",
                figure=training_figure(part, f"{config}{suffix}"),
            ))
            drawn += 1
    return section
