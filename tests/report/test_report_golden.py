"""The full synthetic report is the one recorded in ``golden/``, byte for byte.

The Markdown is kept whole (a failure shows the lines that changed); the HTML without its
embedded figures and the CSV tables are kept as SHA-256 digests (CSV numbers rounded to 9
significant digits first, so that the last bits of a float do not depend on the machine's BLAS),
the figures as their names (their pixels depend on the matplotlib and FreeType versions).

A change of the report's output that is meant must update the record::

    COTRAINCTL_UPDATE_GOLDEN=1 .venv/bin/pytest -q tests/report/test_report_golden.py
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import io
import json
import os
import re
from pathlib import Path

import pytest

from cotrainctl.report import ReportFiles

GOLDEN = Path(__file__).parent / "golden"
MARKDOWN = GOLDEN / "synthetic_report.md"
FINGERPRINT = GOLDEN / "synthetic_report.json"
UPDATE_ENV = "COTRAINCTL_UPDATE_GOLDEN"
FIGURE_DATA = re.compile(r"data:image/png;base64,[A-Za-z0-9+/=]+")
#: lines of the Markdown diff shown when it differs
DIFF_LINES = 60


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _rounded(cell: str) -> str:
    """A CSV cell with a float rounded to 9 significant digits; anything else as written."""
    if not re.fullmatch(r"[-+]?(\d+\.\d*|\.\d+|\d+)([eE][-+]?\d+)?", cell) or cell.isdigit():
        return cell
    return f"{float(cell):.9g}"


def _csv_digest(path: Path) -> str:
    rows = csv.reader(io.StringIO(path.read_text(encoding="utf-8"), newline=""))
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows([_rounded(c) for c in row] for row in rows)
    return _sha256(out.getvalue())


def fingerprint(files: ReportFiles) -> dict[str, object]:
    """What the record keeps of a report besides its Markdown."""
    assert files.html is not None
    return {
        "html_without_figures": _sha256(FIGURE_DATA.sub("data:image/png;base64,", files.html.read_text())),
        "csv": {path.name: _csv_digest(path) for path in sorted(files.csv)},
        "figures": sorted(path.name for path in files.figures),
    }


def test_cells_are_rounded_only_when_they_are_floats() -> None:
    assert _rounded("0.123456789012345") == "0.123456789"
    assert _rounded("1.5e-07") == "1.5e-07"
    assert _rounded("200") == "200" and _rounded("natural") == "natural"
    assert _rounded("0.5 ± 0.1") == "0.5 ± 0.1" and _rounded("") == ""


def test_full_report_is_the_recorded_one(full_report: ReportFiles) -> None:
    assert full_report.markdown is not None
    markdown = full_report.markdown.read_text(encoding="utf-8")
    found = fingerprint(full_report)
    if os.environ.get(UPDATE_ENV) == "1":
        GOLDEN.mkdir(exist_ok=True)
        MARKDOWN.write_text(markdown, encoding="utf-8")
        FINGERPRINT.write_text(json.dumps(found, indent=1, sort_keys=True) + "\n")
    expected = MARKDOWN.read_text(encoding="utf-8")
    if markdown != expected:
        diff = list(difflib.unified_diff(expected.splitlines(), markdown.splitlines(),
                                         "recorded", "built", n=1, lineterm=""))
        pytest.fail(f"the report's Markdown changed ({UPDATE_ENV}=1 records it if meant):\n"
                    + "\n".join(diff[:DIFF_LINES]))
    recorded = json.loads(FINGERPRINT.read_text())
    assert found["figures"] == recorded["figures"]
    changed = sorted(name for name in {*found["csv"], *recorded["csv"]}  # type: ignore[misc]
                     if found["csv"].get(name) != recorded["csv"].get(name))  # type: ignore[attr-defined]
    assert not changed, f"CSV tables changed: {changed} ({UPDATE_ENV}=1 records them if meant)"
    assert found["html_without_figures"] == recorded["html_without_figures"], (
        f"the HTML changed but not the Markdown ({UPDATE_ENV}=1 records it if meant)")
