"""The Offline metrics section (:mod:`cotrainctl.analysis.offline`)."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence

from cotrainctl.analysis.alpha import (
    VERDICT_BEST,
    VERDICT_TIE,
    is_primary,
)
from cotrainctl.analysis.offline import (
    OFFLINE_METRICS,
    SE_OVER_SEEDS,
    SE_OVER_WINDOWS,
    VERDICT_UNTESTED,
    OfflineCell,
    OfflinePoint,
    offline_cells,
)
from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.table import Measure, Table
from cotrainctl.report import figures
from cotrainctl.report.section import FigureItem, Section
from cotrainctl.report.sections.common import (
    MAX_GROUP_FIGURES,
    OFFLINE_NAMES,
    OFFLINE_SPEC,
    TIE_TEXT,
    alpha_columns,
    sizes_text,
    slug,
)

#: Marker of an α whose action MSE is not below the stand-still baseline by more than 2 SE.
STILL_MARK = "†"
STILL_TEXT = "no better than standing still"
NOT_RECORDED = "not recorded"
OFFLINE_SE_NOTE = (
    "± is the SE over training seeds where a cell's α has two or more seeds, else the window "
    "SE recorded with the metric (the SE of the mean over the held-out target test windows, one "
    "seed); the '± over' column says which. The window SE ignores the variance between "
    "training seeds, so it is a lower bound on the real uncertainty. No ± where neither was "
    "recorded."
)
OFFLINE_TIE_NOTE = (
    "★ lowest value of the cell (lower is better) where it is below the runner-up by more than "
    "2 × sqrt(SE₁² + SE₂²); an α with a single seed takes the SE of the cell's seed spread (the "
    "SD between seeds pooled over its α values with several), or its window SE where no α of "
    "the cell has two seeds. 'tie within SE' otherwise; 'untested (1 seed)' where there is "
    "neither (one seed per α and no window SE recorded); ■ natural α."
)
STILL_NOTE = (
    f"stand-still = action MSE of the trivial baseline 'the pusher stays where it is' on the "
    f"same test windows; {STILL_MARK} {STILL_TEXT}: the α's action MSE is not below it by more "
    "than 2 × sqrt(SE² + SE_still²) (the two SEs combined as if independent, which overstates "
    "the SE of a difference on shared windows, so the flag errs towards flagging)."
)


def _offline_measure(point: OfflinePoint | None, markers: str = "") -> Measure:
    if point is None or not point.values:
        return Measure(math.nan)
    return Measure(point.mean, point.se, markers, OFFLINE_SPEC)


def _steps_text(cell: OfflineCell) -> str:
    steps = sorted({v.step for v in cell.values if v.step is not None})
    return ", ".join(str(s) for s in steps) or "—"


def offline_best_text(cell: OfflineCell) -> str:
    """The lowest α's label where it beats the runner-up beyond 2 SE, else why not."""
    if cell.verdict == VERDICT_BEST and cell.best is not None:
        return cell.best.alpha_label
    if cell.verdict == VERDICT_TIE:
        return TIE_TEXT
    return "untested (1 seed)" if cell.verdict == VERDICT_UNTESTED else "—"


def _count_text(counts: set[int], unit: str) -> str:
    low, high = min(counts), max(counts)
    return f"{low} {unit}" if low == high else f"{low}–{high} {unit}"


def offline_interval_text(cell: OfflineCell) -> str:
    """What the ± of a cell's values are over: ``"3 seeds"``, ``"test windows, 1 seed"``,
    both where the cell mixes them, ``"not recorded"`` where no value has an interval."""
    points = list(cell.points) + ([cell.target_only] if cell.target_only else [])
    seeds = {p.n_seeds for p in points if p.se_source == SE_OVER_SEEDS}
    windows = any(p.se_source == SE_OVER_WINDOWS for p in points)
    bare = any(p.se_source is None for p in points)
    parts = []
    if seeds:
        parts.append(_count_text(seeds, "seeds"))
    if windows:
        parts.append("test windows, 1 seed" if not seeds else "test windows where 1 seed")
    if bare and parts:
        parts.append(f"{NOT_RECORDED} for the rest")
    return "; ".join(parts) or NOT_RECORDED


def _still_measure(cell: OfflineCell) -> Measure | str:
    still = cell.stand_still
    return NOT_RECORDED if still is None else _offline_measure(still)


def _still_flags_text(cell: OfflineCell) -> str:
    """The α labels no better than standing still, ``"none"``, or ``"not recorded"``."""
    if cell.stand_still is None:
        return NOT_RECORDED
    flagged = [p.alpha_label for p in cell.no_better_than_still]
    if cell.target_only is not None and cell.target_only.no_better_than_still:
        if "1" not in flagged:
            flagged.append("1 (target-only)")
    return ", ".join(flagged) or "none"


def _markers(cell: OfflineCell, point: OfflinePoint, natural: bool = True) -> str:
    best = cell.best
    return (
        ("★" if best is not None and point is best else "")
        + ("■" if point.natural and natural else "")
        + (STILL_MARK if point.no_better_than_still else "")
    )


def _offline_row(cell: OfflineCell, columns: list[str], compact: bool = False) -> list[object]:
    by_label = {point.alpha_label: point for point in cell.points}
    mse = cell.metric == "action_mse"
    values: list[object] = []
    for label in columns:
        point = by_label.get(label)
        values.append(
            _offline_measure(point, _markers(cell, point, natural=not compact)) if point else None
        )
    best_label = offline_best_text(cell)
    if compact:
        return [
            cell.target_demos,
            cell.sim_demos,
            *values,
            best_label,
            _still_measure(cell),
            cell.ratio,
            offline_interval_text(cell),
        ]
    natural = cell.natural
    target_only = cell.target_only
    return [
        cell.config,
        cell.target_demos,
        cell.sim_demos,
        natural.alpha if natural else cell.target_demos / (cell.target_demos + cell.sim_demos),
        *values,
        best_label,
        _offline_measure(target_only, _markers(cell, target_only) if target_only else ""),
        *([_still_measure(cell), _still_flags_text(cell)] if mse else []),
        cell.ratio,
        offline_interval_text(cell),
        _steps_text(cell),
    ]


def offline_table(cells: Sequence[OfflineCell], metric: str) -> Table:
    """One row per cell: the metric of each α at the last checkpoint ± SE, ★ lowest, ratio;
    for the action MSE the stand-still baseline and the α values no better than it."""
    columns = alpha_columns(cells)
    name = OFFLINE_NAMES[metric]
    mse = metric == "action_mse"
    notes = [
        f"Each value is the policy's {name} at its last training checkpoint (the largest step "
        "of its per-checkpoint curve), so every α is compared at the same training length "
        "whichever checkpoint its evaluation chose; seeds of a cell and α are averaged.",
        OFFLINE_SE_NOTE,
        OFFLINE_TIE_NOTE,
        f"cotrained / target-only = lowest {name} among 0 < α < 1 / target-only (α = 1) "
        f"{name}; below 1 means cotraining helped.",
    ]
    if mse:
        notes.append(STILL_NOTE)
    return Table(
        name=f"offline_{metric}",
        title=f"{name[0].upper()}{name[1:]} per (|D_T|, |D_S|) at the last checkpoint",
        columns=[
            "config",
            "|D_T|",
            "|D_S|",
            "natural α",
            *[f"α={c}" for c in columns],
            "best α",
            "target-only",
            *(["stand-still", STILL_TEXT] if mse else []),
            "cotrained / target-only",
            "± over",
            "step",
        ],
        rows=[_offline_row(cell, columns) for cell in cells],
        notes=notes,
    )


def offline_headline_table(cells: Sequence[OfflineCell]) -> Table:
    """The compact action-MSE table printed in the terminal: |D_T|, |D_S|, MSE ± SE per α,
    best α, the stand-still baseline, ratio and what the ± are over."""
    columns = alpha_columns(cells)
    several = len({cell.config for cell in cells}) > 1
    rows = [
        ([cell.config] if several else []) + _offline_row(cell, columns, compact=True)
        for cell in cells
    ]
    return Table(
        name="headline_offline",
        title="Target action MSE at the last checkpoint (lower is better)",
        columns=[
            *(["config"] if several else []),
            "|D_T|",
            "|D_S|",
            *[f"α={c}" for c in columns],
            "best α",
            "stand-still",
            "cotrained / α=1",
            "± over",
        ],
        rows=rows,
        notes=[
            "± SE over seeds, or over the test windows for one seed (a lower bound: it ignores "
            "seed variance). ★ lowest MSE of the cell where it beats the runner-up by more than "
            f"2 SE; {STILL_MARK} {STILL_TEXT} (not below the stand-still baseline by more than "
            "2 SE); cotrained / α=1 below 1 means cotraining helped."
        ],
    )


def _offline_points_rows(cells: Sequence[OfflineCell], metric: str) -> list[list[object]]:
    """The long-format rows of one metric: every α of every cell, target-only baselines too
    where they come from outside the cell's points."""
    rows: list[list[object]] = []
    for cell in cells:
        for point in cell.points:
            flag = point.no_better_than_still
            rows.append(
                [
                    cell.config,
                    cell.target_demos,
                    cell.sim_demos,
                    point.alpha_label,
                    point.alpha,
                    metric,
                    point.mean,
                    point.se,
                    point.se_source or "",
                    len(point.values),
                    ", ".join("—" if step is None else str(step) for step in point.steps),
                    point is cell.best,
                    point.natural,
                    point.stand_still_mean,
                    point.stand_still_se,
                    "" if flag is None else flag,
                ]
            )
    return rows


OFFLINE_POINTS_COLUMNS = [
    "config",
    "target_demos",
    "sim_demos",
    "alpha_label",
    "alpha",
    "metric",
    "mean",
    "se",
    "se_over",
    "n_policies",
    "steps",
    "is_best",
    "is_natural",
    "stand_still_mse",
    "stand_still_se",
    "no_better_than_still",
]


def _offline_missing(by_metric: Mapping[str, list[OfflineCell]]) -> list[str]:
    """Missing notes: baselines, differing last checkpoints, fallbacks, unrecorded SEs."""
    missing: list[str] = []
    first = next(cells for cells in by_metric.values() if cells)
    lacking: dict[str, list[int]] = defaultdict(list)
    for cell in first:
        if cell.target_only is None:
            lacking[cell.config].append(cell.target_demos)
    missing.extend(
        f"{config}: no target-only (α = 1) policy for |D_T| ∈ {sizes_text(sizes)}, no "
        "cotrained / target-only ratio"
        for config, sizes in lacking.items()
    )
    every = {v for cells in by_metric.values() for cell in cells for v in cell.values}
    steps = sorted({v.step for v in every if v.from_curve and v.step is not None})
    if len(steps) > 1:
        missing.append(
            f"the last checkpoints differ between policies (steps {', '.join(map(str, steps))}): "
            "not every value is at the same training length"
        )
    fallback = sorted({v.policy_id for v in every if not v.from_curve})
    if fallback:
        missing.append(
            f"{len(fallback)} policies have no per-checkpoint curve; their value at the "
            "evaluated checkpoint is shown instead"
        )
    no_se = sorted({v.policy_id for v in every if v.se is None})
    if no_se:
        missing.append(
            f"window SE not recorded for {len(no_se)} policies: a single seed of theirs has no "
            "interval"
        )
    return missing


def offline_section(results: SweepResults) -> Section:
    """Target action MSE and test loss of each α at the last checkpoint, per cell."""
    section = Section(
        id="offline",
        title="Offline metrics",
        text=[
            "For every (configuration, |D_T|, |D_S|) cell: the action MSE of fully denoised "
            "actions and the denoising (test) loss on held-out target demos, for each α, the α "
            "with the lowest MSE, the target-only (α = 1) value and cotrained / target-only = "
            "lowest value among 0 < α < 1 / α = 1 value (below 1 means cotraining helped). "
            "Every policy contributes its value at its **last training checkpoint**, so all "
            "policies are compared at the same training length regardless of which checkpoint "
            "their evaluation chose. These numbers need no rollouts.",
            "Intervals are ± SE over training seeds where an α has two or more, else ± the SE "
            "over the test windows recorded with the metric (one seed; a lower bound on the real "
            "uncertainty, since it ignores the variance between training seeds). The action MSE "
            "stands beside the **stand-still** baseline, the action MSE of a pusher that does "
            f"not move on the same windows; {STILL_MARK} marks an α {STILL_TEXT}.",
        ],
    )
    by_metric = {m: offline_cells(results.policies, m, where=is_primary) for m in OFFLINE_METRICS}
    if not any(by_metric.values()):
        return section.lacking(
            "no cotrained policy (|D_T| > 0 and |D_S| > 0) has a held-out target action MSE or "
            "test loss recorded"
        )
    rows: list[list[object]] = []
    for metric, cells in by_metric.items():
        if not cells:
            section.missing.append(f"{OFFLINE_NAMES[metric]}: not recorded for any policy")
            continue
        section.tables.append(offline_table(cells, metric))
        rows.extend(_offline_points_rows(cells, metric))
    section.tables.append(
        Table(
            name="offline_points",
            title="Offline metrics per (configuration, |D_T|, |D_S|, α)",
            columns=list(OFFLINE_POINTS_COLUMNS),
            rows=rows,
            display=False,
        )
    )
    section.missing.extend(_offline_missing(by_metric))
    mse = by_metric["action_mse"]
    flagged = [(c, p) for c in mse for p in c.no_better_than_still]
    if flagged:
        section.text.append(
            f"**{len(flagged)} (cell, α) {'point is' if len(flagged) == 1 else 'points are'} "
            f"{STILL_TEXT}:** "
            + "; ".join(
                f"{c.config} |D_T|={c.target_demos} |D_S|={c.sim_demos} α={p.alpha_label}"
                for c, p in flagged
            )
            + "."
        )
    groups: dict[str, list[OfflineCell]] = defaultdict(list)
    for cell in mse:
        groups[cell.config].append(cell)
    drawable = {k: v for k, v in groups.items() if any(len(c.points) >= 2 for c in v)}
    for index, (config, members) in enumerate(drawable.items()):
        if index >= MAX_GROUP_FIGURES:
            section.missing.append(
                f"{len(drawable) - MAX_GROUP_FIGURES} more configurations not drawn"
            )
            break
        section.figures.append(
            FigureItem(
                name=f"offline_action_mse_{slug(config)}",
                caption=f"Target action MSE vs α at the last checkpoint: {config}",
                figure=figures.offline_alpha_figure(members, config, "target action MSE"),
            )
        )
    return section
