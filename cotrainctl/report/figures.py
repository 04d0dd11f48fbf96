"""Matplotlib figures of the report.

Figures are built on :class:`matplotlib.figure.Figure` objects with the Agg canvas, never
through pyplot, so building a report needs no display and leaves no global state behind.
Colours follow the paper: target data red, sim data blue.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from cotrainctl.analysis.alpha import AlphaCell
from cotrainctl.analysis.behaviour import mean_behaviour_curve
from cotrainctl.analysis.comparisons import Comparison, SearchComparison, SweepCurve
from cotrainctl.analysis.offline import OfflineCell
from cotrainctl.analysis.results import KnnResult, ProbeResult
from cotrainctl.analysis.scaling import PlateauCurve, PowerLawSummary
from cotrainctl.analysis.stats import plateau_verdict
from cotrainctl.sim.geometry import get_shape
from cotrainctl.sim.initial_conditions import DEFAULT_GOAL, DEFAULT_HOME

TARGET_COLOUR = "#d62728"
SIM_COLOUR = "#1f77b4"
POLICY_COLOUR = "#e6a817"
ARM_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf")
DPI = 100
PUSHER_RADIUS = 0.015


def new_figure(columns: int = 1, rows: int = 1, width: float = 4.2, height: float = 3.4) -> Figure:
    """A figure with an Agg canvas sized for ``columns`` × ``rows`` panels."""
    figure = Figure(figsize=(width * columns, height * rows), dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def png_bytes(figure: Figure) -> bytes:
    """The figure encoded as PNG."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=DPI, facecolor="white")
    return buffer.getvalue()


def _size_colours(sizes: Sequence[int]) -> dict[int, tuple]:
    cmap = colormaps["viridis"]
    ordered = sorted(set(sizes))
    span = max(len(ordered) - 1, 1)
    return {size: cmap(0.85 * i / span) for i, size in enumerate(ordered)}


def _alpha_panels(cells: Sequence[Any]) -> tuple[Figure, list[tuple[Axes, list[tuple[Any, Any]]]]]:
    """The layout of an α figure: one panel per |D_T| (titled, α on x), each with its cells in
    |D_S| order and the colour of their |D_S|. Cells need ``target_demos`` and ``sim_demos``."""
    targets = sorted({c.target_demos for c in cells})
    colours = _size_colours([c.sim_demos for c in cells])
    figure = new_figure(columns=len(targets))
    axes = figure.subplots(1, len(targets), squeeze=False, sharey=True)[0]
    panels = []
    for axis, target in zip(axes, targets, strict=True):
        axis.set_title(f"|D_T| = {target}")
        axis.set_xlabel("α (probability of a target sample)")
        chosen = sorted((c for c in cells if c.target_demos == target), key=lambda c: c.sim_demos)
        panels.append((axis, [(c, colours[c.sim_demos]) for c in chosen]))
    return figure, panels


def _alpha_line(
    axis: Axes,
    points: Sequence[tuple[float, float, float]],
    colour: Any,
    label: str,
    best: tuple[float, float] | None,
    natural: tuple[float, float] | None,
) -> None:
    """One |D_S| line of an α figure: (α, value, SE) points with bars, ★ at ``best`` and ■ at
    ``natural`` (each an (α, value) pair or None)."""
    axis.errorbar(
        [p[0] for p in points],
        [p[1] for p in points],
        yerr=[0.0 if math.isnan(p[2]) else p[2] for p in points],
        color=colour,
        marker="o",
        markersize=3,
        capsize=2,
        label=label,
    )
    for mark, size, at in (("*", 15, best), ("s", 7, natural)):
        if at is not None:
            axis.plot(
                *at,
                marker=mark,
                markersize=size,
                color=colour,
                markeredgecolor="black",
                linestyle="none",
            )


def alpha_curves_figure(cells: Sequence[AlphaCell], title: str) -> Figure:
    """Success vs α, one panel per |D_T|, one line per |D_S|; ★ optimum, ■ natural α, SE bars.

    A line gets its ★ only where the best α beats the runner-up by more than 2 × the SE of the
    difference (:attr:`~cotrainctl.analysis.alpha.AlphaCell.ranked_best`). A cell without an
    α = 1 policy of its own ends at the target-only policy it is compared with (one per |D_T|,
    trained beside another |D_S|), as its table row does.
    """
    figure, panels = _alpha_panels(cells)
    for axis, target_cells in panels:
        for cell, colour in target_cells:
            best, natural = cell.ranked_best, cell.natural
            points = [(p.alpha, p.success, p.se) for p in cell.points]
            shared = cell.target_only
            if shared is not None and shared.n_trials and all(p.alpha != 1.0
                                                              for p in cell.points):
                points.append((1.0, shared.success, shared.se))
            _alpha_line(
                axis,
                points,
                colour,
                f"|D_S|={cell.sim_demos}",
                None if best is None else (best.alpha, best.success),
                None if natural is None else (natural.alpha, natural.success),
            )
        axis.set_ylim(-0.02, 1.02)
        axis.set_xlim(-0.03, 1.03)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7, loc="lower center")
    panels[0][0].set_ylabel("success rate")
    figure.suptitle(f"{title}\n(★ best α beyond 2 SE of the runner-up, ■ natural α)",
                    fontsize=9)
    return figure


#: Draw the y axis on a log scale when the largest value is this many times the smallest.
LOG_SPAN = 10.0


def offline_alpha_figure(cells: Sequence[OfflineCell], title: str, ylabel: str) -> Figure:
    """An offline metric vs α, one panel per |D_T|, one line per |D_S|; ★ lowest, ■ natural α.

    Bars are ± SE over seeds where a cell and α have several, else ± the window SE recorded
    with the metric (none where it was not recorded). Where the cells carry the stand-still baseline
    (action MSE), it is a dashed horizontal line in the colour of its |D_S|. The y axis is
    logarithmic when the values (baselines included) span more than :data:`LOG_SPAN` times.
    """
    figure, panels = _alpha_panels(cells)
    stills = {id(c): c.stand_still for c in cells}
    values = [p.mean for c in cells for p in c.points if p.mean > 0] + [
        s.mean for s in stills.values() if s is not None and s.mean > 0
    ]
    log_y = bool(values) and max(values) > LOG_SPAN * min(values)
    any_still = False
    for axis, target_cells in panels:
        for cell, colour in target_cells:
            best, natural = cell.best, cell.natural
            _alpha_line(
                axis,
                [(p.alpha, p.mean, p.se) for p in cell.points],
                colour,
                f"|D_S|={cell.sim_demos}",
                None if best is None else (best.alpha, best.mean),
                None if natural is None else (natural.alpha, natural.mean),
            )
        levels = [
            (still.mean, colour, c.sim_demos)
            for c, colour in target_cells
            if (still := stills[id(c)]) is not None
        ]
        if levels:
            any_still = True
        if levels and all(math.isclose(v, levels[0][0], rel_tol=1e-6) for v, _, _ in levels):
            # the cells of a panel share the target test set: one baseline
            axis.axhline(
                levels[0][0], color="black", linestyle="--", linewidth=1, label="stand-still"
            )
        else:
            for value, colour, sim in levels:
                axis.axhline(
                    value,
                    color=colour,
                    linestyle="--",
                    linewidth=1,
                    label=f"stand-still |D_S|={sim}",
                )
        axis.set_xlim(-0.03, 1.03)
        if log_y:
            axis.set_yscale("log")
        axis.grid(alpha=0.3, which="both")
        axis.legend(fontsize=7)
    panels[0][0].set_ylabel(f"{ylabel} (last checkpoint)")
    dashed = ", dashed: stand-still baseline" if any_still else ""
    figure.suptitle(f"{title}\n(★ lowest beyond 2 SE of the runner-up, ■ natural α{dashed})",
                    fontsize=9)
    return figure


def _label_sizes(axis: Axes, sizes: Sequence[int]) -> None:
    """Tick a log axis at the data sizes themselves, in plain numbers (no 3×10¹ minor labels
    running into each other when the sizes span less than two decades)."""
    from matplotlib.ticker import NullFormatter

    axis.set_xticks(list(sizes))
    axis.set_xticklabels([str(n) for n in sizes])
    axis.xaxis.set_minor_formatter(NullFormatter())


def _finish_rate_axis(axis: Axes, sizes: Sequence[int] | None, xlabel: str, ylabel: str,
                      title: str) -> None:
    """A success rate against numbers of demos: log x (ticked at ``sizes`` when given), the
    rate's range on y, grid, legend and title."""
    axis.set_xscale("log")
    if sizes is not None:
        _label_sizes(axis, sizes)
    axis.set_xlabel(xlabel)
    axis.set_ylabel(ylabel)
    axis.set_ylim(-0.02, 1.02)
    axis.grid(alpha=0.3, which="both")
    axis.legend(fontsize=7)
    axis.set_title(title)


def plateau_figure(curves: Sequence[PlateauCurve], title: str) -> Figure:
    """Best-α success vs |D_S| (log x), one line per |D_T|, target-only levels dashed."""
    figure = new_figure(width=5.6, height=3.8)
    axis = figure.subplots()
    colours = _size_colours([c.target_demos for c in curves])
    for curve in curves:
        colour = colours[curve.target_demos]
        label = f"|D_T|={curve.target_demos}"
        if curve.test is not None:
            label += f" ({plateau_verdict(curve.test)}, p={curve.test.p_value:.2f})"
        axis.errorbar(
            curve.sim_demos,
            [p.success for p in curve.best],
            yerr=[0.0 if math.isnan(p.se) else p.se for p in curve.best],
            color=colour,
            marker="o",
            capsize=2,
            label=label,
        )
        base = curve.target_only.get(curve.target_demos)
        if base is not None and base.n_trials:
            axis.axhline(base.success, color=colour, linestyle="--", linewidth=1)
    _finish_rate_axis(axis, sorted({n for curve in curves for n in curve.sim_demos}),
                      "|D_S| (sim demos)", "best-α success rate",
                      f"{title}   (dashed: target-only)")
    return figure


def equivalent_data_figure(curves: Sequence[PlateauCurve], title: str) -> Figure:
    """The target-only curve vs |D_T| and, per |D_T|, the best cotrained policy as an arrow."""
    figure = new_figure(width=5.6, height=3.8)
    axis = figure.subplots()
    baseline = curves[0].target_only
    sizes = sorted(baseline)
    axis.errorbar(
        sizes,
        [baseline[s].success for s in sizes],
        yerr=[0.0 if math.isnan(baseline[s].se) else baseline[s].se for s in sizes],
        color="black",
        marker="o",
        capsize=2,
        label="target only (α = 1)",
    )
    colours = _size_colours([c.target_demos for c in curves])
    for curve in curves:
        candidates = [e for e in curve.equivalent if e is not None]
        if not candidates:
            continue
        best = max(candidates, key=lambda e: e.success)
        colour = colours[curve.target_demos]
        axis.annotate(
            "",
            xy=(best.equivalent_target_demos, best.success),
            xytext=(curve.target_demos, best.success),
            arrowprops={"arrowstyle": "->", "color": colour, "linewidth": 1.5},
        )
        prefix = {"lower": "≥", "upper": "≤"}.get(best.bound, "")
        axis.plot(
            curve.target_demos,
            best.success,
            marker="*",
            markersize=13,
            color=colour,
            markeredgecolor="black",
            linestyle="none",
            label=f"best cotrained, |D_T|={curve.target_demos}: {prefix}×{best.multiplier:.1f}",
        )
    _finish_rate_axis(axis, sorted({*sizes, *(c.target_demos for c in curves)}),
                      "|D_T| (target demos)", "success rate", f"{title}: equivalent target data")
    return figure


def _cell_name(cell: tuple) -> str:
    real, target, sim = cell
    text = f"|D_T|={target}\n|D_S|={sim}"
    return text + "\n(real)" if real else text


def comparison_figure(comparison: Comparison) -> Figure:
    """Grouped bars: one group per cell, one bar per arm, SE bars."""
    cells = list(comparison.cells)
    figure = new_figure(width=max(4.5, 1.2 * len(cells) + 2.0), height=3.6)
    axis = figure.subplots()
    width = 0.8 / max(len(comparison.arms), 1)
    for index, arm in enumerate(comparison.arms):
        xs, ys, errors = [], [], []
        for position, cell in enumerate(cells):
            point = comparison.cells[cell].get(arm)
            if point is None:
                continue
            xs.append(position + (index - (len(comparison.arms) - 1) / 2) * width)
            ys.append(point.success)
            errors.append(0.0 if math.isnan(point.se) else point.se)
        axis.bar(
            xs,
            ys,
            width=width,
            yerr=errors,
            capsize=2,
            label=arm,
            color=ARM_COLOURS[index % len(ARM_COLOURS)],
        )
    axis.set_xticks(range(len(cells)), [_cell_name(c) for c in cells], fontsize=7)
    axis.set_ylabel("best-α success rate")
    axis.set_ylim(0, 1.05)
    axis.grid(alpha=0.3, axis="y")
    axis.legend(fontsize=7)
    axis.set_title(comparison.title)
    return figure


def _numeric(levels: Sequence[object]) -> list[float] | None:
    try:
        return [float(level) for level in levels]  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None


def _positions(curves: Sequence[SweepCurve], log_x: bool) -> tuple[list[list[float]], bool]:
    """x positions of every curve's levels and whether the axis can be logarithmic.

    Numeric levels are placed at their values; if any level is not a number, all levels go on
    a shared categorical axis in first-seen order.
    """
    numeric = [_numeric(curve.levels) for curve in curves]
    if all(xs is not None for xs in numeric):
        values = [xs for xs in numeric if xs is not None]
        return values, log_x and all(min(xs) > 0 for xs in values)
    order = list(dict.fromkeys(str(level) for curve in curves for level in curve.levels))
    return [[float(order.index(str(level))) for level in curve.levels] for curve in curves], False


def sweep_curves_figure(
    curves: Sequence[SweepCurve], xlabel: str, title: str, log_x: bool = False
) -> Figure:
    """Best-α success vs a swept setting, one line per (series, cell), plain baseline dashed."""
    figure = new_figure(width=5.6, height=3.8)
    axis = figure.subplots()
    positions, logarithmic = _positions(curves, log_x)
    for index, (curve, xs) in enumerate(zip(curves, positions, strict=True)):
        colour = ARM_COLOURS[index % len(ARM_COLOURS)]
        axis.errorbar(
            xs,
            [p.success for p in curve.points],
            yerr=[0.0 if math.isnan(p.se) else p.se for p in curve.points],
            color=colour,
            marker="o",
            capsize=2,
            label=f"{curve.name}, {_cell_name(curve.cell).replace(chr(10), ', ')}",
        )
        if curve.baseline is not None:
            axis.axhline(curve.baseline.success, color=colour, linestyle="--", linewidth=1)
    if any(_numeric(curve.levels) is None for curve in curves):
        labels = list(dict.fromkeys(str(level) for curve in curves for level in curve.levels))
        axis.set_xticks(range(len(labels)), labels)
    if logarithmic:
        axis.set_xscale("log")
    axis.set_xlabel(xlabel)
    axis.set_ylabel("best-α success rate")
    axis.set_ylim(-0.02, 1.02)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=7)
    axis.set_title(f"{title}   (dashed: vanilla)")
    return figure


def shifts_figure(curves: Sequence[SweepCurve]) -> Figure:
    """One panel per shift: bars of best-mixture success per level, the no-shift baseline first."""
    figure = new_figure(columns=min(len(curves), 4), rows=math.ceil(len(curves) / 4), width=3.6)
    axes = figure.subplots(math.ceil(len(curves) / 4), min(len(curves), 4), squeeze=False).ravel()
    for axis, curve in zip(axes, curves, strict=False):
        labels, values, errors, colours = [], [], [], []
        if curve.baseline is not None:
            labels.append("none")
            values.append(curve.baseline.success)
            errors.append(0.0 if math.isnan(curve.baseline.se) else curve.baseline.se)
            colours.append("grey")
        for level, point in zip(curve.levels, curve.points, strict=True):
            labels.append(str(level))
            values.append(point.success)
            errors.append(0.0 if math.isnan(point.se) else point.se)
            colours.append(SIM_COLOUR)
        axis.bar(range(len(values)), values, yerr=errors, capsize=2, color=colours)
        axis.set_xticks(range(len(values)), labels, fontsize=7, rotation=30)
        axis.set_ylim(0, 1.05)
        axis.grid(alpha=0.3, axis="y")
        axis.set_title(f"{curve.name}\n{_cell_name(curve.cell).replace(chr(10), ', ')}", fontsize=9)
    for axis in axes[len(curves) :]:
        axis.set_visible(False)
    axes[0].set_ylabel("best-mixture success")
    return figure


def power_law_figure(summaries: Sequence[PowerLawSummary]) -> Figure:
    """Metric vs |D_S| (log–log), one colour per |D_T|, with the joint fit drawn per |D_T|."""
    figure = new_figure(columns=len(summaries), width=4.6)
    axes = figure.subplots(1, len(summaries), squeeze=False)[0]
    for axis, summary in zip(axes, summaries, strict=True):
        points = summary.points
        sizes = sorted(set(points.target_demos.astype(int).tolist()))
        colours = _size_colours(sizes)
        for size in sizes:
            mask = points.target_demos == size
            axis.scatter(
                points.sim_demos[mask],
                points.values[mask],
                color=colours[size],
                s=14,
                label=f"|D_T|={size}",
            )
            if summary.joint is not None:
                grid = np.geomspace(points.sim_demos[mask].min(), points.sim_demos[mask].max(), 20)
                axis.plot(
                    grid, summary.joint.predict(grid, np.full_like(grid, size)), color=colours[size]
                )
        axis.set_xscale("log")
        axis.set_yscale("log")
        _label_sizes(axis, sorted(set(points.sim_demos.astype(int).tolist())))
        axis.set_xlabel("|D_S|")
        axis.set_ylabel(summary.points.metric.replace("_", " "))
        if summary.joint is not None:
            fit = summary.joint
            axis.set_title(
                f"∝ |D_S|^{fit.a:.3f} · |D_T|^{fit.b:.3f}  (R²={fit.r2:.3f})", fontsize=9
            )
        else:
            axis.set_title(f"{summary.points.metric}: no joint fit", fontsize=9)
        axis.grid(alpha=0.3, which="both")
        axis.legend(fontsize=7)
    return figure


def real_vs_sim_figure(pairs: Sequence) -> Figure:
    """Sim success (x) vs real success (y) of matching evaluations, with SE bars."""
    figure = new_figure(width=4.4, height=4.0)
    axis = figure.subplots()
    for index, pair in enumerate(pairs):
        axis.errorbar(
            pair.sim.success,
            pair.real.success,
            xerr=0.0 if math.isnan(pair.sim.se) else pair.sim.se,
            yerr=0.0 if math.isnan(pair.real.se) else pair.real.se,
            marker="o",
            color=ARM_COLOURS[index % len(ARM_COLOURS)],
            capsize=2,
            label=f"|D_T|={pair.target_demos}, |D_S|={pair.sim_demos}, α={pair.alpha_label}",
        )
    axis.plot([0, 1], [0, 1], color="grey", linestyle="--", linewidth=1)
    axis.set_xlim(-0.02, 1.02)
    axis.set_ylim(-0.02, 1.02)
    axis.set_xlabel("success in simulation")
    axis.set_ylabel("success in the real world")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=6)
    axis.set_title("Real vs sim evaluations")
    return figure


def _draw_goal_and_home(axis: Axes) -> None:
    """The slider's footprint at the goal pose (green) and the pusher's home (circle)."""
    gx, gy, _ = DEFAULT_GOAL
    for box in get_shape("T").boxes:
        axis.add_patch(
            Rectangle(
                (gx + box.cx - box.width / 2, gy + box.cy - box.height / 2),
                box.width,
                box.height,
                facecolor="green",
                alpha=0.35,
                edgecolor="none",
            )
        )
    axis.add_patch(Circle(DEFAULT_HOME, PUSHER_RADIUS, fill=False, edgecolor="black"))


def knn_figure(results: Sequence[KnnResult]) -> Figure:
    """The arrow plot: each predicted chunk an arrow coloured by its share of D_T neighbours."""
    cmap = colormaps["coolwarm"]
    norm = Normalize(0.0, 1.0)
    figure = new_figure(columns=len(results), width=4.0, height=4.2)
    axes = figure.subplots(1, len(results), squeeze=False)[0]
    for axis, result in zip(axes, results, strict=True):
        _draw_goal_and_home(axis)
        for chunk, share in zip(result.action_chunks, result.target_share, strict=True):
            colour = cmap(norm(share))
            axis.plot(chunk[:, 0], chunk[:, 1], color=colour, linewidth=1)
            axis.annotate(
                "",
                xy=tuple(chunk[-1]),
                xytext=tuple(chunk[-2] if len(chunk) > 1 else chunk[0]),
                arrowprops={"arrowstyle": "-|>", "color": colour, "linewidth": 1},
            )
        axis.set_aspect("equal")
        axis.autoscale_view()
        axis.set_title(
            f"rollout in {result.env} (k={result.k}, τ={result.tau:g})\n"
            f"mean D_T share {np.mean(result.target_share):.2f}",
            fontsize=9,
        )
        axis.set_xlabel("x [m]")
        axis.set_ylabel("y [m]")
    mappable = ScalarMappable(norm=norm, cmap=cmap)
    figure.colorbar(
        mappable, ax=list(axes), label="share of neighbours from D_T (red) vs D_S (blue)"
    )
    return figure


def behaviour_figure(series: dict[str, list[np.ndarray]], hz: float | None = None) -> Figure:
    """Mean normalized slider error over time per dataset and policy, with SE bands."""
    figure = new_figure(width=5.6, height=3.8)
    axis = figure.subplots()
    fixed = {"D_T": TARGET_COLOUR, "D_S": SIM_COLOUR}
    policies = [label for label in series if label not in fixed]
    # one colour per policy, greens to yellows (the demos keep the target red and sim blue)
    palette = colormaps["summer"](np.linspace(0.0, 0.85, max(len(policies), 1)))
    colours = {label: palette[i] for i, label in enumerate(policies)}
    for label, curves in series.items():
        summary = mean_behaviour_curve(curves)
        colour = fixed.get(label, colours.get(label, POLICY_COLOUR))
        steps = np.arange(len(summary.mean)) / (hz or 1.0)
        axis.plot(steps, summary.mean, color=colour, label=f"{label} (n={summary.count})")
        axis.fill_between(
            steps, summary.mean - summary.se, summary.mean + summary.se, color=colour, alpha=0.2
        )
    axis.set_xlabel("time [s]" if hz else "sample")
    axis.set_ylabel("normalized slider error")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=7)
    axis.set_title("Behaviour: mean normalized slider error")
    return figure


def probes_figure(probes: Sequence[ProbeResult], names: dict[str, str]) -> Figure:
    """Held-out probe accuracy per policy and location; chance level dashed."""
    policies = list(dict.fromkeys(p.policy_id for p in probes))
    locations = list(dict.fromkeys(p.location for p in probes))
    figure = new_figure(width=max(4.5, 1.4 * len(policies) + 2), height=3.6)
    axis = figure.subplots()
    width = 0.8 / len(locations)
    for index, location in enumerate(locations):
        xs, ys = [], []
        for position, policy in enumerate(policies):
            match = [p for p in probes if p.policy_id == policy and p.location == location]
            if match:
                xs.append(position + (index - (len(locations) - 1) / 2) * width)
                ys.append(match[0].accuracy)
        axis.bar(xs, ys, width=width, label=location, color=ARM_COLOURS[index % len(ARM_COLOURS)])
    axis.axhline(0.5, color="grey", linestyle="--", linewidth=1)
    axis.set_xticks(range(len(policies)), [names.get(p, p[:10]) for p in policies], fontsize=7)
    axis.set_ylim(0, 1.05)
    axis.set_ylabel("held-out accuracy (sim vs target)")
    axis.legend(fontsize=7)
    axis.set_title("Binary probes   (dashed: chance)")
    return figure


def alpha_search_figure(comparisons: Sequence[SearchComparison]) -> Figure:
    """Per searched cell: the trials' (α, objective) by order, and the grid curve if any."""
    figure = new_figure(columns=len(comparisons), width=3.8)
    axes = figure.subplots(1, len(comparisons), squeeze=False, sharey=True)[0]
    for axis, comparison in zip(axes, comparisons, strict=True):
        search = comparison.search
        order = np.arange(len(search.trials))
        axis.scatter(
            [t.alpha for t in search.trials],
            [t.objective for t in search.trials],
            c=order,
            cmap="plasma",
            s=20,
            label="search trials",
        )
        if search.best is not None:
            axis.plot(
                search.best.alpha,
                search.best.objective,
                marker="*",
                markersize=14,
                color=POLICY_COLOUR,
                markeredgecolor="black",
                linestyle="none",
                label="search best",
            )
        if comparison.grid is not None:
            points = comparison.grid.points
            axis.plot(
                [p.alpha for p in points],
                [p.success for p in points],
                color="grey",
                marker="o",
                markersize=3,
                label="grid",
            )
            best = comparison.grid.ranked_best
            if best is not None:
                axis.plot(
                    best.alpha,
                    best.success,
                    marker="*",
                    markersize=11,
                    color="grey",
                    markeredgecolor="black",
                    linestyle="none",
                )
        axis.set_title(f"|D_T|={search.target_demos}, |D_S|={search.sim_demos}", fontsize=9)
        axis.set_xlabel("α")
        axis.set_xlim(-0.03, 1.03)
        axis.set_ylim(-0.02, 1.02)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=6)
    axes[0].set_ylabel("objective (success rate)")
    return figure


def compare_best_figure(series: dict[str, list[PlateauCurve]]) -> Figure:
    """Best-α success vs |D_S| for two sweeps side by side (solid A, dashed B)."""
    figure = new_figure(width=5.8, height=3.8)
    axis = figure.subplots()
    sizes = [c.target_demos for curves in series.values() for c in curves]
    colours = _size_colours(sizes or [0])
    for style, (name, curves) in zip(("-", "--", ":"), series.items(), strict=False):
        for curve in curves:
            axis.errorbar(
                curve.sim_demos,
                [p.success for p in curve.best],
                yerr=[0.0 if math.isnan(p.se) else p.se for p in curve.best],
                color=colours[curve.target_demos],
                linestyle=style,
                marker="o",
                capsize=2,
                label=f"{name}: |D_T|={curve.target_demos}",
            )
    _finish_rate_axis(axis, None, "|D_S|", "best-α success rate", "Best-α success, side by side")
    return figure
