"""Ties within SE, trials and seeds in the tables, the Paper claims and Reproducibility sections."""

from __future__ import annotations

import csv
import io

from rich.console import Console

from cotrainctl.analysis.alpha import alpha_cells
from cotrainctl.analysis.results import PolicyResult, SweepResults
from cotrainctl.analysis.table import Measure, Table
from cotrainctl.analysis.task_outputs import policy_result_from_eval, training_environment
from cotrainctl.report import build_report, figures, headline_tables
from cotrainctl.report.sections import build_sections
from cotrainctl.report.sections.common import TIE_TEXT
from cotrainctl.report.sections.reproducibility import collect_environment
from cotrainctl.settings.coords import CellCoords

ENVIRONMENT = {"cotrainctl": "9.9.9", "torch threads": "7", "CPU count": "64"}


def _policy(
    index: int,
    target: int,
    sim: int | None,
    alpha: float,
    successes: int,
    trials: int = 100,
    seed: int = 0,
    training: dict | None = None,
) -> PolicyResult:
    return PolicyResult(
        f"p{index}",
        f"e{index}",
        CellCoords(target_demos=target, sim_demos=sim, alpha=alpha, seed=seed),
        n_trials=trials,
        n_success=successes,
        training=training or {},
    )


def _sweep() -> SweepResults:
    """|D_T| = 10: α = 0.5 beats 0.25 beyond 2 SE, two seeds each; |D_T| = 50: a tie."""
    policies = [
        _policy(0, 10, 500, 0.25, 20, seed=0),
        _policy(1, 10, 500, 0.25, 24, seed=1),
        _policy(2, 10, 500, 0.5, 60, seed=0, training={"device": "cuda:0", "torch_threads": 4}),
        _policy(3, 10, 500, 0.5, 66, seed=1, training={"device": "cuda:0", "torch_threads": 4}),
        _policy(4, 10, None, 1.0, 30, seed=0),
        _policy(5, 50, 500, 0.25, 50),
        _policy(6, 50, 500, 0.5, 55),
        _policy(7, 50, None, 1.0, 45),
    ]
    return SweepResults(name="ties", policies=policies)


def _sections(results: SweepResults) -> dict:
    return {s.id: s for s in build_sections(results, n_bootstrap=10, environment=ENVIRONMENT)}


def _table(results: SweepResults, name: str) -> Table:
    return next(t for s in _sections(results).values() for t in s.tables if t.name == name)


def _rows(table: Table) -> list[dict[str, object]]:
    return [dict(zip(table.columns, row, strict=True)) for row in table.rows]


def test_best_alpha_table_stars_only_beyond_two_se_and_shows_trials_and_seeds():
    table = _table(_sweep(), "best_alpha")
    decided, tied = _rows(table)
    assert decided["best α"] == "0.5"
    assert str(decided["α=0.5"]) == "0.630 ± 0.034 ★ (n=200, 2 seeds)"
    assert str(decided["α=0.25"]) == "0.220 ± 0.029 (n=200, 2 seeds)"
    assert str(decided["target-only"]) == "0.300 ± 0.046 (n=100, 1 seed)"
    assert tied["best α"] == TIE_TEXT
    assert not any("★" in str(value) for value in tied.values())
    assert str(tied["α=0.5"]) == "0.550 ± 0.050 (n=100, 1 seed)"
    assert any("tie within SE" in note and "2 × the standard error" in note for note in table.notes)


def test_tie_has_no_star_in_figure_csv_or_terminal(tmp_path):
    results = _sweep()
    cells = alpha_cells(results.policies)
    figure = figures.alpha_curves_figure(cells, "vanilla (sim)")
    stars = [line for axis in figure.axes for line in axis.lines if line.get_marker() == "*"]
    assert [tuple(s.get_xydata()[0]) for s in stars] == [(0.5, 0.63)]  # |D_T| = 10 only
    files = build_report(results, tmp_path, formats=("csv",), environment=ENVIRONMENT)
    by_name = {path.stem: path for path in files.csv}
    points = list(csv.DictReader(by_name["alpha_points"].open()))
    assert [(p["target_demos"], p["alpha"]) for p in points if p["is_best"] == "True"] == [
        ("10", "0.5")
    ]
    assert {p["n_seeds"] for p in points if p["target_demos"] == "10"} == {"2"}
    best = list(csv.DictReader(by_name["best_alpha"].open()))
    assert best[0]["α=0.5 n"] == "200" and best[0]["α=0.5 seeds"] == "2"
    assert best[1]["best α"] == TIE_TEXT
    console = Console(file=io.StringIO(), width=300, record=True)
    for table in headline_tables(results):
        console.print(table)
    text = console.export_text()
    assert TIE_TEXT in text and "(n=200, 2 seeds)" in text


def test_measure_text_and_csv_with_trials_and_seeds():
    measure = Measure(0.417, 0.045, "★", n_trials=120, n_seeds=3)
    assert str(measure) == "0.417 ± 0.045 ★ (n=120, 3 seeds)"
    assert str(Measure(0.5, 0.05, n_trials=20, n_seeds=1)) == "0.500 ± 0.050 (n=20, 1 seed)"
    assert str(Measure(0.5, 0.05)) == "0.500 ± 0.050"
    table = Table("t", "T", ["cell", "success"], rows=[["a", measure], ["b", None]])
    header, rows = table.csv_table()
    assert header == ["cell", "success", "success se", "success n", "success seeds"]
    assert rows == [["a", "0.417", "0.045", 120, 3], ["b", "", "", "", ""]]


def test_plateau_table_reads_the_two_se_interval():
    results = SweepResults(
        name="plateau",
        policies=[_policy(i, 10, s, 0.5, 10, trials=20) for i, s in enumerate((500, 2000, 4000))],
    )
    (row,) = _rows(_table(results, "plateaus"))
    assert row["verdict"] == "undecided"  # flat, but 20 trials cannot tell it from a rise
    assert row["trials (seeds) per |D_S|"] == "20 (1), 20 (1), 20 (1)"


def test_claims_section_in_markdown_html_csv_and_terminal(tmp_path):
    results = _sweep()
    files = build_report(results, tmp_path, formats=("md", "html", "csv"), environment=ENVIRONMENT)
    markdown = files.markdown.read_text()
    assert "## Paper claims" in markdown and "- [Paper claims](#claims)" in markdown
    assert "| a | cotraining beats target-only at the smallest \\|D_T\\| | holds |" in markdown
    assert "Evidence per claim" in markdown
    assert "<h2>Paper claims</h2>" in files.html.read_text()
    rows = list(csv.DictReader(next(p for p in files.csv if p.stem == "claims").open()))
    by_claim = {}
    for row in rows:
        by_claim.setdefault(row["claim"], []).append(row)
    assert by_claim["a"][0]["claim_verdict"] == "holds"
    assert by_claim["a"][0]["scope"] == "|D_T|=10, |D_S|=500"
    assert by_claim["b"][0]["claim_verdict"] == "holds"  # gain 0.33 at 10 vs 0.10 at 50
    assert by_claim["c"][0]["claim_verdict"] == "not testable"
    assert by_claim["c"][0]["summary"].startswith("not testable in this sweep: needs")
    assert any(m.startswith("claims c, ") for m in files.missing["claims"])
    console = Console(file=io.StringIO(), width=300, record=True)
    for table in headline_tables(results):
        console.print(table)
    assert "Paper claims" in console.export_text()


def test_claims_section_collapses_when_nothing_is_testable():
    results = SweepResults(name="one", policies=[_policy(0, 10, 500, 0.5, 3)])
    section = _sections(results)["claims"]
    assert section.absent and len(section.missing) == 1
    assert section.missing[0].startswith("claims a, b, c, d, e, f, g, ")


def test_reproducibility_section_records_report_and_training_environment(tmp_path):
    section = _sections(_sweep())["reproducibility"]
    environment, training = section.tables
    assert [row for row in environment.rows] == [[k, v] for k, v in ENVIRONMENT.items()]
    assert _rows(training) == [
        {"device": "cuda:0", "torch threads": "4", "policies": 2},
        {"device": "not recorded", "torch threads": "not recorded", "policies": 6},
    ]
    files = build_report(_sweep(), tmp_path, formats=("md",), environment=ENVIRONMENT)
    markdown = files.markdown.read_text()
    assert "## Reproducibility" in markdown and "| torch threads | 7 |" in markdown


def test_collect_environment_names_versions_threads_and_platform():
    environment = collect_environment()
    assert list(environment) == [
        "cotrainctl",
        "Python",
        "numpy",
        "torch",
        "drake",
        "torch threads",
        "platform",
        "machine",
        "CPU count",
    ]
    assert environment["torch threads"].isdigit() or "not installed" in environment["torch threads"]
    assert environment["CPU count"].isdigit()


def test_training_environment_is_read_from_summary_or_policy_json():
    assert training_environment({"device": "cpu", "torch_threads": 2, "final_loss": 0.1}) == {
        "device": "cpu",
        "torch_threads": 2,
    }
    policy_json = {"metrics": {"1000": {"device": "cuda"}, "2000": {"torch_threads": 8}}}
    assert training_environment(policy_json) == {"torch_threads": 8, "device": "cuda"}
    named = {"device": "cuda", "device_name": "NVIDIA H100", "torch_threads": 16, "x": 1}
    assert training_environment(named) == {
        "device": "cuda",
        "device_name": "NVIDIA H100",
        "torch_threads": 16,
    }
    results = SweepResults(name="gpu", policies=[_policy(0, 10, 500, 0.5, 3, training=named)])
    (row,) = _table(results, "training_environment").rows
    assert row == ["cuda (NVIDIA H100)", "16", 1]
    assert training_environment({"checkpoints": [1000]}) == {}
    assert training_environment(None) == {}
    result = policy_result_from_eval(
        "p",
        "e",
        CellCoords(alpha=0.5),
        {"best_checkpoint": "1000", "per_checkpoint": {"1000": {"n": 4, "successes": 1}}},
        training={"device": "cuda:0"},
    )
    assert result.training == {"device": "cuda:0"}
    again = PolicyResult.from_dict(result.to_dict())
    assert again.training == {"device": "cuda:0"}
