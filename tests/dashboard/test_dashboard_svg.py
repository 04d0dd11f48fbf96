"""Inline SVG charts: ticks, scales, escaping, empty data."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import pytest

from cotrainctl.dashboard.svg import Series, line_chart, nice_ticks

NS = "{http://www.w3.org/2000/svg}"


def test_nice_ticks_are_round_and_cover_the_range() -> None:
    assert nice_ticks(0, 1) == pytest.approx([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    assert nice_ticks(3, 97) == [20, 40, 60, 80]
    assert nice_ticks(5, 5) == [5]


def test_chart_is_valid_svg_with_escaped_labels() -> None:
    svg = line_chart([Series("<b>loss</b>", [(0, 1.0), (10, 0.5), (20, 0.25)]),
                      Series("test & more", [(10, 0.7)])],
                     title="a <script>", x_label="step", y_label="loss", log_y=False)
    root = ET.fromstring(svg)  # well-formed XML: nothing unescaped broke it
    assert root.tag == f"{NS}svg"
    assert "<script>" not in svg and "&lt;script&gt;" in svg and "&lt;b&gt;loss" in svg
    polylines = root.findall(f"{NS}polyline")
    assert [p.get("data-series") for p in polylines] == ["<b>loss</b>", "test & more"]
    xs = [float(v.split(",")[0]) for v in polylines[0].get("points", "").split()]
    assert xs == sorted(xs) and len(xs) == 3
    # the single point of the second series is drawn as a marker
    assert len(root.findall(f"{NS}circle")) == 1


def test_log_axis_for_values_spanning_decades_and_error_bars() -> None:
    svg = line_chart([Series("mse", [(0, 1.0), (1, 0.01), (2, 0.0001)],
                             errors=[None, 0.001, None])], y_label="MSE")
    assert "MSE (log)" in svg
    assert len(re.findall(r'class="errorbar"', svg)) == 1
    assert "no data yet" in line_chart([Series("empty", [])], title="t")


def test_non_finite_values_are_left_out() -> None:
    svg = line_chart([Series("loss", [(0, 1.0), (1, float("nan")), (2, float("inf")), (3, 0.5)],
                             errors=[float("nan"), None, None, 0.1])], log_y=False)
    root = ET.fromstring(svg)
    (line,) = root.findall(f"{NS}polyline")
    assert len(line.get("points", "").split()) == 2
    assert "nan" not in svg.lower() and len(re.findall(r'class="errorbar"', svg)) == 1


def test_error_bars_stay_inside_a_fixed_range_and_many_series_get_a_legend_below() -> None:
    svg = line_chart([Series("0/2", [(10, 0.0)], errors=[0.306])], y_range=(-0.04, 1.04),
                     height=280)
    (bar,) = [e for e in ET.fromstring(svg).iter(f"{NS}line") if e.get("class") == "errorbar"]
    bottom = 28 + (280 - 28 - 40)  # the plot frame's lower edge
    assert float(bar.get("y1", "0")) <= bottom + 0.1
    many = line_chart([Series(f"s{i}", [(0, i), (1, i + 1)]) for i in range(9)], height=280)
    root = ET.fromstring(many)
    assert int(root.get("height", "0")) > 280  # rows of legend below the plot
    assert len(root.findall(f"{NS}polyline")) == 9


def test_parallel_chart_axes_categories_missing_values_and_escaping() -> None:
    from cotrainctl.dashboard.svg import Axis, Item, parallel_chart

    svg = parallel_chart(
        [Axis("|D_S|", [10, 100, 1000], "log"), Axis("strategy", ["vanilla", "<b>x</b>", None],
                                                     "category"),
         Axis("success", [0.0, 0.5, None], limits=(0.0, 1.0)), Axis("const", [3, 3, 3])],
        [Item("a"), Item("b <i>", dashed=True, note="b & more"), Item("c", href="/policies/c")],
        title="cells <script>")
    root = ET.fromstring(svg)
    lines = [e for e in root.iter(f"{NS}polyline") if e.get("class") == "pc-line"]
    assert [line.get("data-item") for line in lines] == ["a", "b <i>", "c"]
    assert "<script>" not in svg and "&lt;b&gt;x&lt;/b&gt;" in svg
    ys = [[float(p.split(",")[1]) for p in line.get("points", "").split()] for line in lines]
    assert ys[0][0] > ys[1][0] > ys[2][0]  # log |D_S|: larger is higher, evenly by decade
    assert abs((ys[0][0] - ys[1][0]) - (ys[1][0] - ys[2][0])) < 0.2
    assert ys[2][1] == ys[2][2] > max(ys[0][1], ys[1][1])  # missing: the n/a mark below
    assert ys[0][3] == ys[1][3] == ys[2][3]  # one value: one tick, mid-axis
    assert lines[1].get("stroke-dasharray") and "n/a" in svg
    assert "no data yet" in parallel_chart([Axis("x", [])], [])
