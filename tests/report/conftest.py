"""Fixtures of the report tests: one full synthetic report, built once for the folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from cotrainctl.analysis.results import SweepResults
from cotrainctl.report import ReportFiles, build_report
from cotrainctl.testing.sweeps import synthetic_sweep


@pytest.fixture(scope="package")
def synthetic() -> SweepResults:
    return synthetic_sweep(seed=0)


#: The report's own environment in the full report (the Reproducibility section), fixed so that
#: the report is the same on every machine (``test_report_golden.py`` compares it byte for byte).
ENVIRONMENT = {"cotrainctl": "test", "Python": "test", "platform": "test"}


@pytest.fixture(scope="package")
def full_report(synthetic: SweepResults, tmp_path_factory: pytest.TempPathFactory) -> ReportFiles:
    out: Path = tmp_path_factory.mktemp("report")
    return build_report(synthetic, out, n_bootstrap=100, environment=ENVIRONMENT)
