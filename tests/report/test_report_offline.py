"""Offline-metrics section, best α without signal, the recipe block and "Not in this sweep"."""

from __future__ import annotations

import csv
import io
import math

import pytest
from rich.console import Console

from cotrainctl.analysis.alpha import alpha_cells
from cotrainctl.analysis.offline import offline_cells
from cotrainctl.analysis.results import PolicyResult, SweepResults
from cotrainctl.analysis.table import Measure, Table
from cotrainctl.report import build_report, figures, headline_tables
from cotrainctl.report.sections import build_sections
from cotrainctl.report.sections.common import NO_SIGNAL_NOTE
from cotrainctl.settings.coords import CellCoords

NATURAL = 10 / 510


def _policy(
    index: int,
    target: int,
    sim: int,
    alpha: float,
    successes: int,
    mse: dict[int, float] | None = None,
    chosen: float | None = None,
    label: str = "",
    seed: int = 0,
    loss: dict[int, float] | None = None,
) -> PolicyResult:
    cell = {
        "target_demos": target,
        "sim_demos": sim,
        "alpha": alpha,
        "alpha_label": label or f"{alpha:g}",
        "seed": seed,
    }
    return PolicyResult(
        f"p{index}",
        f"e{index}",
        CellCoords(**cell),
        n_trials=50,
        n_success=successes,
        best_checkpoint=1000,
        action_mse=chosen,
        action_mse_curve=mse or {},
        test_loss_curve=loss or {},
    )


def _sweep() -> SweepResults:
    """Cell (10, 500) with offline metrics whose last checkpoint differs from the chosen one,
    and cell (50, 500) where no α succeeded."""
    policies = [
        _policy(0, 10, 500, 0.0, 2, {1000: 2.5, 2000: 2.0}, 2.5),
        _policy(1, 10, 500, NATURAL, 20, {1000: 0.9, 2000: 0.5}, 0.9, label="natural"),
        _policy(2, 10, 500, 0.5, 30, {1000: 0.4, 2000: 0.3}, 0.4, seed=0, loss={2000: 0.06}),
        _policy(3, 10, 500, 0.5, 40, {1000: 0.2, 2000: 0.2}, 0.2, seed=1, loss={2000: 0.04}),
        # target-only gets worse with training: chosen 0.4 at step 1000, last 0.5
        _policy(4, 10, 500, 1.0, 10, {1000: 0.4, 2000: 0.5}, 0.4, loss={2000: 0.1}),
        *(_policy(5 + i, 50, 500, a, 0) for i, a in enumerate((0.25, 0.5, 1.0))),
    ]
    return SweepResults(name="offline", policies=policies)


def _table(results: SweepResults, name: str) -> Table:
    sections = build_sections(results, n_bootstrap=10)
    return next(t for s in sections for t in s.tables if t.name == name)


def _row(table: Table, **values: object) -> dict[str, object]:
    rows = [dict(zip(table.columns, row, strict=True)) for row in table.rows]
    return next(r for r in rows if all(r[k] == v for k, v in values.items()))


def test_offline_table_compares_last_checkpoints_and_averages_seeds():
    table = _table(_sweep(), "offline_action_mse")
    assert table.columns == [
        "config",
        "|D_T|",
        "|D_S|",
        "natural α",
        "α=0",
        "α=natural",
        "α=0.5",
        "α=1",
        "best α",
        "target-only",
        "stand-still",
        "no better than standing still",
        "cotrained / target-only",
        "± over",
        "step",
    ]
    (row,) = table.rows
    values = dict(zip(table.columns, row, strict=True))
    half = values["α=0.5"]
    assert isinstance(half, Measure)
    # mean of the seeds' last values (0.3, 0.2), SE over the two seeds
    assert (half.value, half.markers) == (pytest.approx(0.25), "★")
    assert half.se == pytest.approx(0.05)
    assert values["α=natural"].value == pytest.approx(0.5)
    assert values["α=natural"].markers == "■"
    assert values["α=1"].value == pytest.approx(0.5) and values["α=1"].markers == ""
    assert values["α=0"].value == pytest.approx(2.0)
    assert values["best α"] == "0.5"
    assert values["target-only"].value == pytest.approx(0.5)
    # 0.25 / 0.5 at the last checkpoint (the chosen checkpoints would give 0.3 / 0.4 = 0.75)
    assert values["cotrained / target-only"] == pytest.approx(0.5)
    assert values["step"] == "2000"
    # no window SE, no stand-still baseline recorded
    assert values["stand-still"] == "not recorded"
    assert values["no better than standing still"] == "not recorded"
    assert values["± over"] == "2 seeds; not recorded for the rest"
    assert [str(v) for v in row].count("0.250 ± 0.0500 ★") == 1
    assert any("last training checkpoint" in note for note in table.notes)


def test_offline_test_loss_table_and_csv(tmp_path):
    files = build_report(_sweep(), tmp_path, formats=("csv",))
    by_name = {path.stem: path for path in files.csv}
    assert {"offline_action_mse", "offline_test_loss", "offline_points"} <= set(by_name)
    (loss,) = list(csv.DictReader(by_name["offline_test_loss"].open()))
    assert float(loss["α=0.5"]) == pytest.approx(0.05)
    assert loss["best α"] == "0.5"
    assert float(loss["cotrained / target-only"]) == pytest.approx(0.5)
    (mse,) = list(csv.DictReader(by_name["offline_action_mse"].open()))
    assert float(mse["α=0.5"]) == pytest.approx(0.25) and float(mse["α=0.5 se"]) == 0.05
    points = list(csv.DictReader(by_name["offline_points"].open()))
    best = [p for p in points if p["is_best"] == "True"]
    assert [(p["metric"], p["alpha_label"]) for p in best] == [
        ("action_mse", "0.5"),
        ("test_loss", "0.5"),
    ]
    # no window SEs recorded: the section says so
    assert files.missing["offline"] == [
        "window SE not recorded for 5 policies: a single seed of theirs has no interval",
    ]


def test_offline_section_notes_what_it_lacks():
    results = _sweep()
    results.policies[1].action_mse_curve = {1000: 0.9}  # trained for fewer steps
    results.policies[2].action_mse_curve = {}  # no curve: the chosen value (0.4) stands in
    sections = {s.id: s for s in build_sections(results, n_bootstrap=10)}
    missing = sections["offline"].missing
    assert any("last checkpoints differ between policies (steps 1000, 2000)" in m for m in missing)
    assert "1 policies have no per-checkpoint curve" in " ".join(missing)
    assert any("no target-only" in m for m in missing) is False
    without = SweepResults(name="none", policies=[_policy(0, 10, 500, 0.5, 3)])
    section = next(s for s in build_sections(without) if s.id == "offline")
    assert section.absent
    assert section.missing == [
        "no cotrained policy (|D_T| > 0 and |D_S| > 0) has a held-out target action MSE or "
        "test loss recorded"
    ]


def test_offline_section_placed_after_best_alpha_with_a_figure(tmp_path):
    ids = [s.id for s in build_sections(_sweep(), n_bootstrap=10)]
    assert ids[ids.index("best-alpha") + 1] == "offline"
    files = build_report(_sweep(), tmp_path, formats=("md",))
    assert "figures/offline_action_mse_vanilla.png" in files.markdown.read_text()


def test_offline_figure_stars_the_lowest_and_uses_log_scale_for_wide_spans():
    cells = offline_cells(_sweep().policies, "action_mse")
    figure = figures.offline_alpha_figure(cells, "vanilla", "target action MSE")
    (axis,) = figure.axes
    stars = [line for line in axis.lines if line.get_marker() == "*"]
    assert [tuple(s.get_xydata()[0]) for s in stars] == [pytest.approx((0.5, 0.25))]
    assert axis.get_yscale() == "linear"  # 0.25 … 2.0 spans 8×
    results = _sweep()
    results.policies[0].action_mse_curve = {2000: 5.0}  # now 0.25 … 5.0, 20×
    wide = figures.offline_alpha_figure(
        offline_cells(results.policies, "action_mse"), "vanilla", "target action MSE"
    )
    assert wide.axes[0].get_yscale() == "log"


def test_all_zero_cell_has_no_best_alpha():
    table = _table(_sweep(), "best_alpha")
    zero = _row(table, **{"|D_T|": 50})
    assert zero["best α"] == "—" and zero["improvement ×"] is None
    assert not any("★" in str(v) for v in zero.values())
    ranked = _row(table, **{"|D_T|": 10})
    assert ranked["best α"] == "0.5" and "★" in str(ranked["α=0.5"])
    assert NO_SIGNAL_NOTE in table.notes
    points = _table(_sweep(), "alpha_points")
    flags = [row[10] for row in points.rows if row[2] == 50]
    assert flags == [False, False, False]


def test_best_alpha_footnote_only_when_a_cell_has_no_signal():
    results = _sweep()
    results.policies = results.policies[:5]
    assert NO_SIGNAL_NOTE not in _table(results, "best_alpha").notes


def test_alpha_curves_draw_no_star_without_signal():
    cells = alpha_cells(_sweep().policies)
    zero = [c for c in cells if c.target_demos == 50]
    figure = figures.alpha_curves_figure(zero, "vanilla (sim)")
    assert not [line for line in figure.axes[0].lines if line.get_marker() == "*"]
    figure = figures.alpha_curves_figure(cells, "vanilla (sim)")
    ranked = [line for axis in figure.axes for line in axis.lines if line.get_marker() == "*"]
    assert [tuple(s.get_xydata()[0]) for s in ranked] == [pytest.approx((0.5, 0.7))]


def _terminal_rows(text: str) -> list[list[str]]:
    """The cells of every row (header and body) of rich tables printed as text."""
    return [
        [cell.strip() for cell in line.replace("┃", "│").split("│")[1:-1]]
        for line in text.splitlines()
        if line.count("│") + line.count("┃") >= 3
    ]


def test_headline_tables_show_offline_mse_and_no_best_without_signal():
    console = Console(file=io.StringIO(), width=250, record=True)
    for table in headline_tables(_sweep()):
        console.print(table)
    text = console.export_text()
    best, _, offline = text.partition("Target action MSE at the last checkpoint")
    header, row = _terminal_rows(offline)[:2]
    assert header == ["|D_T|", "|D_S|", "α=0", "α=natural", "α=0.5", "α=1", "best α"] + [
        "stand-still",
        "cotrained / α=1",
        "± over",
    ]
    assert row[:9] == [
        "10",
        "500",
        "2.00",
        "0.500",
        "0.250 ± 0.0500 ★",
        "0.500",
        "0.5",
        "not recorded",
        "0.500",
    ]
    header, *rows = _terminal_rows(best)[:3]
    zero = dict(zip(header, rows[1], strict=True))
    assert (zero["|D_T|"], zero["best α"], zero["best"], zero["improvement ×"]) == (
        "50",
        "—",
        "—",
        "—",
    )
    assert "no signal to rank" in best


def test_recipe_text_is_shown_verbatim(tmp_path):
    text = (
        "# Quickstart: a small study.\n"
        "#   cotrainctl run recipes/quickstart.yaml\n"
        "name: quickstart\n"
        "train: {steps: 800, lr: 3.0e-4}\n"
        "sweep:\n  alpha: [natural, 0.5, 1]\n"
    )
    results = _sweep()
    results.recipe = {"text": text, "path": "recipes/quickstart.yaml"}
    files = build_report(results, tmp_path, formats=("md", "html"))
    markdown = files.markdown.read_text()
    assert "```yaml\n" + text.rstrip() + "\n```" in markdown
    assert "`recipes/quickstart.yaml`" in markdown and '\\"' not in markdown
    assert "# Quickstart: a small study.\n#   cotrainctl run" in files.html.read_text()


def test_recipe_mapping_is_dumped_in_its_own_order():
    results = _sweep()
    results.recipe = {"name": "x", "train": {"steps": 5}, "datasets": {"target": {"demos": 3}}}
    recipe = next(s for s in build_sections(results) if s.id == "recipe")
    assert recipe.code == "name: x\ntrain:\n  steps: 5\ndatasets:\n  target:\n    demos: 3\n"
    results.recipe = {"text": None, "path": "recipes/x.yaml"}
    recipe = next(s for s in build_sections(results) if s.id == "recipe")
    assert recipe.code is None and "recipes/x.yaml" in recipe.missing[0]


def test_sections_without_data_collapse_into_not_in_this_sweep(tmp_path):
    results = _sweep()
    results.policies = results.policies[1:]  # no sim-only policy: Best α gets a Missing note
    files = build_report(results, tmp_path, formats=("md", "html"))
    markdown = files.markdown.read_text()
    contents, _, body = markdown.partition('<a id="overview"></a>')
    assert "- [Finetuning comparison](#finetuning) — _not in this sweep_" in contents
    assert contents.rstrip().endswith("- [Not in this sweep](#not-in-sweep)")
    # sections with data stay in full, Missing notes included
    assert "## Best α" in body and "## Offline metrics" in body
    assert "> - vanilla (sim): no sim-only (α = 0) policy for \\|D_S\\| ∈ {500}" in body
    head, _, absent = body.partition("## Not in this sweep")
    assert "## Finetuning comparison" not in body and "## Binary probes" not in body
    lines = [line for line in absent.splitlines() if line.startswith("- ")]
    titles = [line.split("**")[1] for line in lines]
    assert titles.index("Finetuning comparison") < titles.index("Binary probes")
    probes = next(line for line in lines if "Binary probes" in line)
    assert probes == (
        '- <a id="probes"></a>**Binary probes**: no probe results (add probes to the '
        "recipe's `analysis:` block)"
    )
    ablations = next(line for line in lines if "**Ablations**" in line)
    assert ablations.count(";") == 2  # its three reasons on one line
    page = files.html.read_text()
    section = page[page.index('<section id="not-in-sweep">') :]
    assert '<li id="probes"><strong>Binary probes</strong>: no probe results' in section
    assert "<h2>Binary probes</h2>" not in page and "<h2>Best α</h2>" in page
    assert '<a href="#not-in-sweep">' in page
    # what each section lacks is still reported for all of them
    assert files.missing["probes"] and files.missing["finetuning"]


def test_only_sections_with_nothing_but_missing_notes_are_absent():
    results = _sweep()
    results.policies = results.policies[1:]
    sections = {s.id: s for s in build_sections(results)}
    assert sections["overview"].always_shown and not sections["overview"].absent
    assert sections["best-alpha"].missing and not sections["best-alpha"].absent
    assert sections["knn"].absent and sections["plateaus"].absent
    assert sections["recipe"].absent  # no recipe recorded
    empty = next(s for s in build_sections(SweepResults(name="x")) if s.id == "overview")
    assert not empty.absent  # the overview is always rendered in full


# -- intervals and the stand-still baseline -----------------------------------------------------
def _recorded(
    index: int, alpha: float, mse: float, se: float, still: float = 0.3, label: str = ""
) -> PolicyResult:
    """A one-seed policy of cell (10, 500) from a store that records window SEs and the
    stand-still baseline at every checkpoint."""
    policy = _policy(index, 10, 500, alpha, 10, {1000: 2 * mse, 2000: mse}, 2 * mse, label=label)
    policy.action_mse_se_curve = {1000: 2 * se, 2000: se}
    policy.test_loss_curve = {2000: 10 * mse}
    policy.test_loss_se_curve = {2000: 10 * se}
    policy.stand_still_mse_curve = {1000: still, 2000: still}
    policy.stand_still_mse_se_curve = {1000: 0.005, 2000: 0.005}
    return policy


def _windowed_sweep(better: float) -> SweepResults:
    """One seed per α: α = 0.5 at ``better`` ± 0.01 against the runner-up α = 0.25 at
    0.20 ± 0.01 (2 SE of the difference = 0.028); α = 0 no better than standing still."""
    return SweepResults(
        name="windows",
        policies=[
            _recorded(0, 0.0, 0.29, 0.01),
            _recorded(1, 0.25, 0.20, 0.01),
            _recorded(2, 0.5, better, 0.01),
            _recorded(3, 1.0, 0.25, 0.01),
        ],
    )


@pytest.mark.parametrize(("better", "best"), [(0.18, "tie within SE"), (0.15, "0.5")])
def test_one_seed_is_ranked_with_the_window_se(better, best):
    table = _table(_windowed_sweep(better), "offline_action_mse")
    row = _row(table, **{"|D_T|": 10})
    assert row["best α"] == best
    half = row["α=0.5"]
    assert (half.value, half.se) == (pytest.approx(better), pytest.approx(0.01))
    assert half.markers == ("★" if best == "0.5" else "")
    assert row["± over"] == "test windows, 1 seed"
    assert any("lower bound on the real uncertainty" in note for note in table.notes)
    assert any("window SE where no α" in note for note in table.notes)
    loss = _row(_table(_windowed_sweep(better), "offline_test_loss"), **{"|D_T|": 10})
    assert loss["α=0.5"].se == pytest.approx(0.1)
    assert "stand-still" not in _table(_windowed_sweep(better), "offline_test_loss").columns


def test_stand_still_column_and_flag():
    results = _windowed_sweep(0.15)
    table = _table(results, "offline_action_mse")
    row = _row(table, **{"|D_T|": 10})
    still = row["stand-still"]
    assert isinstance(still, Measure)
    assert (still.value, still.se) == (pytest.approx(0.3), pytest.approx(0.005))
    # α = 0 at 0.29 ± 0.01 is within 2 · sqrt(0.01² + 0.005²) = 0.022 of 0.3
    assert row["no better than standing still"] == "0"
    assert row["α=0"].markers == "†" and row["α=0.25"].markers == ""
    assert str(row["α=0"]) == "0.290 ± 0.0100 †"
    assert any("pusher stays where it is" in note for note in table.notes)
    section = next(s for s in build_sections(results, n_bootstrap=10) if s.id == "offline")
    assert any(
        "no better than standing still:** vanilla |D_T|=10 |D_S|=500 α=0" in t for t in section.text
    )
    assert section.missing == []
    # the figure draws the baseline as one dashed line (every |D_S| shares the test set)
    figure = figures.offline_alpha_figure(
        offline_cells(results.policies, "action_mse"), "vanilla", "target action MSE"
    )
    (axis,) = figure.axes
    dashed = [line for line in axis.lines if line.get_linestyle() == "--"]
    assert len(dashed) == 1 and dashed[0].get_ydata()[0] == pytest.approx(0.3)
    assert "stand-still" in figure.get_suptitle()


def test_intervals_and_baseline_reach_the_csv_and_the_terminal(tmp_path):
    files = build_report(_windowed_sweep(0.15), tmp_path, formats=("csv",))
    by_name = {path.stem: path for path in files.csv}
    (mse,) = list(csv.DictReader(by_name["offline_action_mse"].open()))
    assert float(mse["α=0.5 se"]) == pytest.approx(0.01)
    assert float(mse["stand-still"]) == pytest.approx(0.3)
    assert float(mse["stand-still se"]) == pytest.approx(0.005)
    assert mse["no better than standing still"] == "0"
    assert mse["± over"] == "test windows, 1 seed"
    points = list(csv.DictReader(by_name["offline_points"].open()))
    assert {"se", "se_over", "stand_still_mse", "stand_still_se", "no_better_than_still"} <= set(
        points[0]
    )
    by_point = {(p["metric"], p["alpha_label"]): p for p in points}
    zero = by_point[("action_mse", "0")]
    assert (zero["se_over"], zero["no_better_than_still"]) == ("windows", "True")
    assert float(zero["stand_still_mse"]) == pytest.approx(0.3)
    assert by_point[("action_mse", "0.5")]["no_better_than_still"] == "False"
    assert by_point[("test_loss", "0.5")]["stand_still_mse"] == ""
    assert by_point[("test_loss", "0.5")]["no_better_than_still"] == ""
    console = Console(file=io.StringIO(), width=250, record=True)
    for table in headline_tables(_windowed_sweep(0.15)):
        console.print(table)
    _, _, offline = console.export_text().partition("Target action MSE at the last checkpoint")
    header, row = _terminal_rows(offline)[:2]
    values = dict(zip(header, row, strict=True))
    assert values["α=0.5"] == "0.150 ± 0.0100 ★" and values["α=0"] == "0.290 ± 0.0100 †"
    assert values["stand-still"] == "0.300 ± 0.00500"
    assert values["± over"] == "test windows, 1 seed"


def test_a_policy_without_window_se_beside_others_renders(tmp_path):
    results = _windowed_sweep(0.15)
    # a policy at a new α, the runner-up, without window SE or stand-still baseline
    results.policies.append(_policy(9, 10, 500, 0.75, 5, {2000: 0.17}, 0.17))
    again = SweepResults.from_dict(results.to_dict())
    files = build_report(again, tmp_path, formats=("md", "html", "csv"))
    markdown = files.markdown.read_text()
    assert "## Offline metrics" in markdown and "stand-still" in markdown
    row = _row(_table(again, "offline_action_mse"), **{"|D_T|": 10})
    assert math.isnan(row["α=0.75"].se) and str(row["α=0.75"]) == "0.170"
    assert row["± over"] == "test windows, 1 seed; not recorded for the rest"
    # the runner-up has no SE: the difference cannot be judged
    assert row["best α"] == "untested (1 seed)"
    assert files.missing["offline"] == [
        "window SE not recorded for 1 policies: a single seed of theirs has no interval",
    ]
    no_se_only = SweepResults(name="no-se", policies=[_policy(0, 10, 500, 0.5, 3, {5: 0.2})])
    files = build_report(no_se_only, tmp_path / "no-se", formats=("md", "html", "csv"))
    row = _row(_table(no_se_only, "offline_action_mse"), **{"|D_T|": 10})
    assert (row["stand-still"], row["± over"]) == ("not recorded", "not recorded")
    assert "not recorded" in files.markdown.read_text()
