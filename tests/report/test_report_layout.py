"""The report's sections package mirrors the analyses: one module per analysis module."""

from __future__ import annotations

from pathlib import Path

import cotrainctl.analysis
import cotrainctl.report.sections

SECTIONS = Path(cotrainctl.report.sections.__file__).parent
ANALYSIS = Path(cotrainctl.analysis.__file__).parent
#: section modules with no analysis module of their own: shared helpers, and sections that
#: show the sweep's records (counts, the training runs, failures, the environment, the recipe)
REPORT_ONLY = {"common", "overview", "training", "checkpoints", "failures", "reproducibility",
               "recipe"}


def test_every_section_module_mirrors_an_analysis_module() -> None:
    modules = {p.stem for p in SECTIONS.glob("*.py")} - {"__init__"}
    analyses = {p.stem for p in ANALYSIS.glob("*.py")} - {"__init__"}
    assert REPORT_ONLY <= modules
    assert sorted(modules - REPORT_ONLY - analyses) == []
    assert {"alpha", "scaling", "power_laws", "comparisons", "offline", "probes", "claims"} <= (
        modules & analyses)
