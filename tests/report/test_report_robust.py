"""Sections build from arbitrary subsets of a sweep: unfinished evaluations, lone cells, gaps."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cotrainctl.analysis.alpha import alpha_cells
from cotrainctl.report.sections import build_sections


@pytest.mark.parametrize("seed", range(6))
def test_sections_build_from_random_subsets(synthetic, seed):
    rng = np.random.default_rng(seed)
    keep = rng.random(len(synthetic.policies)) < rng.uniform(0.05, 0.6)
    policies = [p for p, k in zip(synthetic.policies, keep, strict=True) if k]
    # some evaluations have not finished a single trial yet
    policies = [
        dataclasses.replace(p, n_trials=0, n_success=0) if rng.random() < 0.1 else p
        for p in policies
    ]
    results = dataclasses.replace(
        synthetic,
        policies=policies,
        probes=synthetic.probes[: rng.integers(0, 3)],
        knn=synthetic.knn[: rng.integers(0, 3)],
        alpha_searches=synthetic.alpha_searches[: rng.integers(0, 3)],
    )
    sections = build_sections(results, n_bootstrap=20)
    assert len(sections) == 22  # every section, Compute included
    for section in sections:
        assert section.tables or section.figures or section.missing or section.id == "recipe"
        for item in section.figures:
            item.figure.clear()


def test_unfinished_evaluations_do_not_count(synthetic):
    unfinished = [dataclasses.replace(p, n_trials=0, n_success=0) for p in synthetic.policies[:5]]
    cells = alpha_cells(unfinished + synthetic.policies[5:10])
    for cell in cells:
        assert all(point.pooled.n_trials > 0 for point in cell.points)
        assert not math.isnan(cell.best.success)


def test_the_overview_shows_tags_and_a_hostile_note_as_plain_text(tmp_path) -> None:
    from cotrainctl.analysis.results import SweepResults
    from cotrainctl.report.build import build_report

    note = "see **this** <script>alert(1)</script> [x](http://evil) a_b"
    files = build_report(SweepResults(name="labelled", tags=["baseline", "v2"], note=note),
                         tmp_path, ("md", "html"))
    markdown = files.markdown.read_text()
    assert "Tags: `baseline`, `v2`." in markdown
    assert "\\<script\\>" in markdown and "<script>" not in markdown
    page = files.html.read_text()
    assert "<script>alert" not in page and "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert "**this** " in page and "[x](http://evil)" in page  # shown as written
