"""The report renders every section, from full and from missing data, in every format."""

from __future__ import annotations

import base64
import csv
import io
import re

import numpy as np
import pytest
from PIL import Image
from rich.console import Console

from cotrainctl.analysis.results import PolicyResult, SweepResults
from cotrainctl.report import build_report, compare, headline_tables
from cotrainctl.report.sections import build_sections
from cotrainctl.settings.coords import CellCoords

SECTION_TITLES = [
    "Overview",
    "Paper claims",
    "Best α",
    "Offline metrics",
    "Training",
    "Success per checkpoint",
    "α curves",
    "Plateaus and equivalent target data",
    "Finetuning comparison",
    "Distribution shifts",
    "Ablations",
    "Power laws",
    "Real vs sim evaluations",
    "Binary probes",
    "kNN attribution",
    "Behaviour curves",
    "Rollout videos",
    "α search",
    "Failure reasons",
    "Compute",
    "Reproducibility",
    "Recipe",
]


def test_full_report_writes_every_format(full_report):
    markdown = full_report.markdown.read_text()
    for title in SECTION_TITLES:
        if title not in ("Rollout videos", "Compute"):
            assert f"## {title}" in markdown
    # every section of the synthetic sweep has data but the videos (it has no files) and the
    # compute (no attempts, it was read from no store): only they are collapsed, with what they
    # would need
    assert '<a id="compute"></a>**Compute**: no tasks recorded for this sweep' in markdown
    assert ('<a id="rollout-videos"></a>**Rollout videos**: no evaluation recorded videos '
            "(set eval.video_trials") in markdown
    assert markdown.count('<a id="') == len(SECTION_TITLES) + 1  # and "Not in this sweep"
    assert full_report.html.exists()
    assert len(full_report.figures) >= 15
    for path in full_report.figures:
        assert f"figures/{path.name}" in markdown
        with Image.open(path) as image:
            assert image.format == "PNG" and image.size[0] > 300


def test_full_report_sections_complete_except_declared_notes(full_report):
    incomplete = {k: v for k, v in full_report.missing.items() if v}
    # the synthetic sweep lacks only what it says it lacks
    assert set(incomplete) <= {"overview", "plateaus", "claims", "training", "rollout-videos",
                               "compute"}
    # its real-world and baseline policies come without training curves, and the report says so
    assert [m.split(": ")[-1] for m in incomplete["training"]] == ["no train_loss recorded"]
    assert incomplete["overview"] == ["synthetic results: no store was read"]


def test_html_is_self_contained(full_report):
    page = full_report.html.read_text()
    images = re.findall(r'<img [^>]*src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(images) == len(full_report.figures)
    assert not re.search(r'(src|href)="(http|//|file:)', page)
    decoded = Image.open(io.BytesIO(base64.b64decode(images[0])))
    assert decoded.format == "PNG"


def test_csv_tables_hold_the_numbers(full_report, synthetic):
    names = {p.stem for p in full_report.csv}
    assert {
        "best_alpha",
        "alpha_points",
        "plateaus",
        "equivalent_target_data",
        "power_laws",
        "finetuning",
        "shifts",
        "probes",
        "knn",
        "alpha_search",
    } <= names
    points = list(
        csv.DictReader(next(p for p in full_report.csv if p.stem == "alpha_points").open())
    )
    row = next(
        r
        for r in points
        if r["config"] == "vanilla"
        and r["eval"] == "sim"
        and r["target_demos"] == "50"
        and r["sim_demos"] == "2000"
        and r["alpha_label"] == "0.5"
    )
    policy = next(
        p
        for p in synthetic.policies
        if p.target_demos == 50
        and p.sim_demos == 2000
        and p.alpha == 0.5
        and p.strategy == "vanilla"
        and not p.real
        and p.finetune is None
        and not p.sim_shifts
        and not p.variant
    )
    assert int(row["n_success"]) == policy.n_success
    assert float(row["se"]) == pytest.approx(policy.se, rel=1e-5)
    best = list(csv.DictReader(next(p for p in full_report.csv if p.stem == "best_alpha").open()))
    assert "α=0.5 se" in best[0]


def test_power_law_recovers_planted_exponents_of_synthetic_sweep(full_report):
    rows = list(csv.DictReader(next(p for p in full_report.csv if p.stem == "power_laws").open()))
    fits = {r["metric"]: r for r in rows}
    assert float(fits["test_loss"]["a (|D_S|)"]) == pytest.approx(-0.332, abs=0.02)
    assert float(fits["test_loss"]["b (|D_T|)"]) == pytest.approx(-0.397, abs=0.02)
    assert float(fits["action_mse"]["b (|D_T|)"]) == pytest.approx(-0.587, abs=0.02)
    assert float(fits["test_loss"]["R²"]) > 0.95


def test_every_section_renders_without_data(tmp_path):
    files = build_report(
        SweepResults(name="empty", missing=["12 eval tasks not finished"]), tmp_path
    )
    markdown = files.markdown.read_text()
    contents, _, body = markdown.partition("<a id=")
    # the contents keep every section in order; only the overview is rendered in full, the
    # others are one line each (title and what is missing) under "Not in this sweep"
    positions = [contents.index(f"[{title}](#") for title in SECTION_TITLES]
    assert positions == sorted(positions)
    assert "## Overview" in body
    _, _, absent = body.partition("## Not in this sweep")
    for title in SECTION_TITLES[1:]:
        if title == "Reproducibility":  # always shown: the report's own environment
            assert "## Reproducibility" in body
            continue
        assert f"## {title}" not in body
        assert f"**{title}**: " in absent
    for section_id, missing in files.missing.items():
        assert missing, f"section {section_id} does not say what is missing"
    assert "12 eval tasks not finished" in markdown
    assert "no probe results" in markdown and "no Optuna α searches" in markdown
    assert files.figures == []
    assert "Missing:" in files.html.read_text()


def _grid_only(n_trials: int = 50) -> SweepResults:
    rng = np.random.default_rng(0)
    policies = []
    for index, (target, sim, alpha) in enumerate(
        (t, s, a) for t in (10, 50) for s in (500, 2000) for a in (0.0, 0.25, 0.5, 1.0)
    ):
        policies.append(
            PolicyResult(
                policy_id=f"p{index}",
                eval_id=f"e{index}",
                coords=CellCoords(target_demos=target, sim_demos=sim, alpha=alpha),
                n_trials=n_trials,
                n_success=int(rng.integers(0, n_trials)),
            )
        )
    return SweepResults(name="grid-only", policies=policies)


def test_partial_sweep_says_what_each_section_lacks(tmp_path):
    files = build_report(_grid_only(), tmp_path, formats=("md",))
    assert files.missing["best-alpha"] == []
    assert files.missing["alpha-curves"] == []
    assert any("only 2 |D_S| values" in m for m in files.missing["plateaus"])
    assert files.missing["power-laws"] == [
        "test_loss: no values recorded for plain cotrained policies",
        "action_mse: no values recorded for plain cotrained policies",
    ]
    assert files.missing["real-vs-sim"] == ["no real-world evaluations recorded"]
    assert files.html is None and files.csv == []


def test_formats_are_checked(tmp_path):
    with pytest.raises(ValueError, match="formats must be a non-empty subset of md, html, csv"):
        build_report(_grid_only(), tmp_path, formats=("pdf",))


def test_best_alpha_table_marks_best_and_natural():
    sections = build_sections(_grid_only(200))
    table = next(t for s in sections for t in s.tables if t.name == "best_alpha")
    best = table.columns.index("best α")
    for row in table.rows:
        marked = [str(v) for v in row if "★" in str(v)]
        assert len(marked) == (0 if row[best] in ("tie within SE", "—") else 1)
        assert "(n=200, 1 seed)" in str(row[best + 1])  # the target-only baseline


def test_headline_tables_render_in_terminal(synthetic):
    tables = headline_tables(synthetic)
    console = Console(file=io.StringIO(), width=200, record=True)
    for table in tables:
        console.print(table)
    text = console.export_text()
    assert "Best α per cell" in text and "Plateau test" in text and "Joint power-law fits" in text


def test_headline_tables_without_data():
    (table,) = headline_tables(SweepResults(name="empty", missing=["nothing ran"]))
    assert "no evaluated cotrained cells" in table.title


def test_compare_two_sweeps(tmp_path, synthetic):
    from cotrainctl.testing.sweeps import synthetic_sweep

    other = synthetic_sweep(seed=1)
    other.name = "synthetic-seed-1"
    files = compare(synthetic, other, tmp_path, formats=("md", "csv"))
    rows = list(csv.DictReader(next(p for p in files.csv if p.stem == "compare_best_alpha").open()))
    assert len(rows) >= 15
    assert {"synthetic-preview success", "synthetic-seed-1 success", "Δ (B − A)"} <= set(rows[0])
    assert files.figures and "Best α side by side" in files.markdown.read_text()


def test_recipe_report_block_turns_sections_off(tmp_path):
    results = _grid_only()
    results.recipe = {"report": {"plateaus": False, "power_laws": ["action_mse"]}}
    files = build_report(results, tmp_path, formats=("md",))
    assert files.missing["plateaus"] == ["turned off by the recipe (`report.plateaus: false`)"]
    assert files.missing["power-laws"] == [
        "action_mse: no values recorded for plain cotrained policies"
    ]
    assert (
        "Recipe" in files.markdown.read_text() and "plateaus: false" in files.markdown.read_text()
    )


def test_recipe_report_block_rejects_unknown_metric():
    results = _grid_only()
    results.recipe = {"report": {"power_laws": ["success"]}}
    with pytest.raises(ValueError, match="report.power_laws must list metrics of test_loss"):
        build_sections(results)


def test_formats_as_comma_separated_string(tmp_path):
    files = build_report(SweepResults(name="empty"), tmp_path, formats="html, csv")
    assert files.html is not None and files.markdown is None
