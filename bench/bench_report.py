"""Time the report: analyses alone and the full build, on synthetic sweeps of growing size.

    python bench/bench_report.py [--copies 4,16]

The synthetic sweep (:func:`cotrainctl.testing.sweeps.synthetic_sweep`) is repeated ``copies``
times as extra seeds; each size is compared with the sweep itself, measured in the same run:
seconds per policy of the analyses (sections with figures built but not rendered) and of the
whole ``build_report`` into a temporary folder, and seconds per figure of PNG rendering. A ratio
near 1 means the report's cost grows linearly with the sweep.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import Row, emit  # noqa: E402

from cotrainctl.analysis.results import SweepResults  # noqa: E402
from cotrainctl.report import build_report  # noqa: E402
from cotrainctl.report.figures import png_bytes  # noqa: E402
from cotrainctl.report.sections import build_sections  # noqa: E402
from cotrainctl.testing.sweeps import synthetic_sweep  # noqa: E402


def replicate(results: SweepResults, copies: int) -> SweepResults:
    """The sweep with every evaluation repeated ``copies`` times as extra seeds."""
    policies = []
    for copy in range(copies):
        for policy in results.policies:
            coords = dataclasses.replace(policy.coords, seed=copy)
            policies.append(
                dataclasses.replace(
                    policy,
                    policy_id=f"{policy.policy_id}-s{copy}",
                    eval_id=f"{policy.eval_id}-s{copy}",
                    coords=coords,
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


def _copies(text: str) -> list[int]:
    try:
        values = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        values = []
    if not values or min(values) < 2:
        raise argparse.ArgumentTypeError(
            f"expected sizes of 2 or more, comma-separated (e.g. 4,16), got {text!r}")
    return values


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=_copies, default=[4, 16],
                        help="sizes to compare with the sweep itself, as copies of it (4,16)")
    args = parser.parse_args(argv)
    base = synthetic_sweep(seed=0)
    n_base = len(base.policies)
    figures, analyses, render, total = measure(base)
    rows = []
    for copies in args.copies:
        results = replicate(base, copies)
        n = len(results.policies)
        figs, a, r, t = measure(results)
        print(f"{n} policies: {figs} figures, analyses {a:.2f} s, render {r:.2f} s, "
              f"build_report {t:.2f} s", flush=True)
        rows += [
            Row(f"analyses, {n} policies", f"analyses, {n_base} policies", analyses / n_base,
                a / n, "s/policy", higher_is_better=False),
            Row(f"build_report, {n} policies", f"build_report, {n_base} policies",
                total / n_base, t / n, "s/policy", higher_is_better=False),
            Row(f"PNG rendering, {n} policies", f"PNG rendering, {n_base} policies",
                render / figures, r / figs, "s/figure", higher_is_better=False),
        ]
    emit("report", rows, notes=f"{n_base}-policy synthetic sweep: {figures} figures, analyses "
                               f"{analyses:.2f} s, render {render:.2f} s, build_report "
                               f"{total:.2f} s.")


if __name__ == "__main__":
    main()
