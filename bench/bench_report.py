"""Time the report: analyses alone and the full build, on synthetic sweeps of growing size.

    python bench/bench_report.py

Prints one row per sweep size: policies, analyses (sections with figures built but not
rendered), PNG rendering, and the whole build_report into a temporary folder.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

from cotrainctl.analysis.results import SweepResults
from cotrainctl.report import build_report
from cotrainctl.report.figures import png_bytes
from cotrainctl.report.preview import synthetic_sweep
from cotrainctl.report.sections import build_sections


def replicate(results: SweepResults, copies: int) -> SweepResults:
    """The sweep with every evaluation repeated ``copies`` times as extra seeds."""
    policies = []
    for copy in range(copies):
        for policy in results.policies:
            cell = dict(policy.cell, seed=copy)
            policies.append(
                dataclasses.replace(
                    policy,
                    policy_id=f"{policy.policy_id}-s{copy}",
                    eval_id=f"{policy.eval_id}-s{copy}",
                    cell=cell,
                )
            )
    return dataclasses.replace(results, policies=policies)


def measure(results: SweepResults) -> tuple[int, float, float, float]:
    """Figures, seconds of analyses, of PNG rendering, and of the whole build."""
    start = time.perf_counter()
    sections = build_sections(results, n_bootstrap=1000)
    analyses = time.perf_counter() - start
    items = [item for section in sections for item in section.figures]
    start = time.perf_counter()
    for item in items:
        png_bytes(item.figure)
    render = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        build_report(results, Path(folder))
        total = time.perf_counter() - start
    return len(items), analyses, render, total


def main() -> None:
    base = synthetic_sweep(seed=0)
    print(
        f"{'policies':>9} {'figures':>8} {'analyses s':>11} {'render s':>9} {'build_report s':>15}"
    )
    for copies in (1, 4, 16):
        results = replicate(base, copies)
        figures, analyses, render, total = measure(results)
        print(
            f"{len(results.policies):>9} {figures:>8} {analyses:>11.2f} {render:>9.2f} {total:>15.2f}"
        )


if __name__ == "__main__":
    main()
