"""Figures draw what they are given: markers at the right places, sensible axes, edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.patches import Rectangle

from cotrainctl.analysis.alpha import AlphaPoint, Pooled, alpha_cells
from cotrainctl.analysis.comparisons import SweepCurve
from cotrainctl.analysis.results import KnnResult, PolicyResult
from cotrainctl.report import figures
from cotrainctl.settings.coords import CellCoords


def _policy(
    index: int, target: int, sim: int, alpha: float, successes: int, label: str = ""
) -> PolicyResult:
    cell = {
        "target_demos": target,
        "sim_demos": sim,
        "alpha": alpha,
        "alpha_label": label or f"{alpha:g}",
    }
    return PolicyResult(f"p{index}", f"e{index}", CellCoords(**cell), n_trials=50, n_success=successes)


def test_alpha_curves_put_star_on_best_and_square_on_natural():
    natural = 10 / 510
    policies = [
        _policy(0, 10, 500, 0.0, 1),
        _policy(1, 10, 500, natural, 20, "natural"),
        _policy(2, 10, 500, 0.5, 30),
        _policy(3, 10, 500, 1.0, 5),
    ]
    figure = figures.alpha_curves_figure(alpha_cells(policies), "vanilla (sim)")
    (axis,) = figure.axes
    stars = [line for line in axis.lines if line.get_marker() == "*"]
    squares = [line for line in axis.lines if line.get_marker() == "s"]
    assert [tuple(s.get_xydata()[0]) for s in stars] == [(0.5, 0.6)]
    assert tuple(squares[0].get_xydata()[0]) == pytest.approx((natural, 0.4))
    assert axis.get_title() == "|D_T| = 10"
    assert figures.png_bytes(figure)[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_line_without_its_own_target_only_policy_ends_at_the_shared_one():
    # α = 1 trained once per |D_T|, beside |D_S| = 25: the |D_S| = 400 line ends there too
    policies = [
        _policy(0, 4, 25, 0.5, 20),
        _policy(1, 4, 25, 1.0, 5),
        _policy(2, 4, 400, 0.5, 30),
    ]
    cells = alpha_cells(policies)
    assert [c.target_only.n_success for c in cells] == [5, 5]
    (axis,) = figures.alpha_curves_figure(cells, "vanilla (sim)").axes
    lines = {bars.get_label(): bars.lines[0].get_xydata().tolist() for bars in axis.containers}
    assert lines == {"|D_S|=25": [[0.5, 0.4], [1.0, 0.1]],
                     "|D_S|=400": [[0.5, 0.6], [1.0, 0.1]]}


def _point(success: float) -> AlphaPoint:
    return AlphaPoint(0.5, "0.5", False, Pooled(int(success * 100), 100, ("p",)))


def test_sweep_curves_use_log_axis_for_positive_levels_and_categories_otherwise():
    weights = SweepCurve(
        "mmd", (False, 10, 2000), (1e-4, 1e-2, 1.0), tuple(_point(v) for v in (0.3, 0.4, 0.2)), None
    )
    figure = figures.sweep_curves_figure([weights], "λ", "MMD", log_x=True)
    assert figure.axes[0].get_xscale() == "log"
    levels = SweepCurve(
        "camera", (False, 50, 2000), ("-pi/16", "-pi/8"), (_point(0.6), _point(0.5)), _point(0.7)
    )
    figure = figures.sweep_curves_figure([levels], "level", "shift", log_x=True)
    axis = figure.axes[0]
    assert axis.get_xscale() == "linear"
    assert [t.get_text() for t in axis.get_xticklabels()] == ["-pi/16", "-pi/8"]


def test_knn_plot_draws_goal_footprint_around_goal_pose():
    chunks = np.stack([np.linspace([0.6, 0.15], [0.6, 0.05], 8)] * 3)
    result = KnnResult("p", "target", 3, 1.0, chunks, np.array([1.0, 0.5, 0.0]))
    figure = figures.knn_figure([result])
    boxes = [p for p in figure.axes[0].patches if isinstance(p, Rectangle)]
    assert len(boxes) == 2
    # the T's area centroid sits at the goal position (0.587, -0.0355)
    areas = np.array([b.get_width() * b.get_height() for b in boxes])
    centres = np.array(
        [[b.get_x() + b.get_width() / 2, b.get_y() + b.get_height() / 2] for b in boxes]
    )
    np.testing.assert_allclose(
        (areas[:, None] * centres).sum(0) / areas.sum(), [0.587, -0.0355], atol=1e-9
    )


def test_behaviour_figure_with_single_curve_has_zero_band():
    figure = figures.behaviour_figure({"D_T": [np.array([1.0, 0.5, 0.25])]})
    (line,) = figure.axes[0].lines
    np.testing.assert_allclose(line.get_ydata(), [1.0, 0.5, 0.25])


def test_behaviour_figure_gives_each_policy_its_own_colour_and_seconds():
    curves = [np.array([1.0, 0.8, 0.6])]
    series = {"D_T": curves, "policy a": curves, "policy b": curves, "policy c": curves}
    figure = figures.behaviour_figure(series, hz=1.0)
    axis = figure.axes[0]
    colours = [tuple(line.get_color()) if not isinstance(line.get_color(), str)
               else line.get_color() for line in axis.get_lines()]
    assert colours[0] == figures.TARGET_COLOUR
    assert len(set(map(str, colours[1:]))) == 3
    assert axis.get_xlabel() == "time [s]"
