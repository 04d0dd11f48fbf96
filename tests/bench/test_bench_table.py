"""bench/table.py rewrites only each bench's marked figures: hand-written readings and the
sections of benches that did not run this time stay on the page."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _table():  # type: ignore[no-untyped-def]
    sys.path.insert(0, str(ROOT / "bench"))
    spec = importlib.util.spec_from_file_location("bench_table", ROOT / "bench" / "table.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _result(value: float) -> dict:
    machine = {"date": "2026-12-24 12:00 UTC", "code": "abc1234", "host_cpu": "AMD EPYC",
               "cores": 2, "load_average": [1.0, 1.0, 1.0], "python": "3.11.7"}
    return {"bench": "train", "machine": machine, "notes": "the bench's own note",
            "rows": [{"what": "samples/s", "reference": "replica", "ref_value": 10.0,
                      "value": value, "unit": "samples/s", "higher_is_better": True,
                      "extra": {}}]}


PAGE = """# Benchmarks

intro

## train

<!-- bench:train -->
old figures
<!-- /bench:train -->

A reading written by hand.

## sim

Figures of a bench that did not run this time.
"""


def test_only_the_marked_block_changes() -> None:
    table = _table()
    page, unmarked = table.update(PAGE, {"train": _result(20.0)})
    assert unmarked == []
    assert "old figures" not in page and "| 20 |" in page and "the bench's own note" in page
    assert "A reading written by hand." in page and "Figures of a bench that did not run" in page
    assert page.startswith("# Benchmarks\n\nintro\n") and page.count("## train") == 1
    again, _ = table.update(page, {"train": _result(30.0)})
    assert "| 30 |" in again and "| 20 |" not in again and again.count("<!-- bench:train -->") == 1


def test_a_section_without_markers_keeps_its_text_and_a_new_bench_is_appended() -> None:
    table = _table()
    page, unmarked = table.update(PAGE.replace("<!-- bench:train -->\nold figures\n"
                                               "<!-- /bench:train -->\n", "unmarked figures\n"),
                                  {"train": _result(20.0), "newbench": {**_result(5.0),
                                                                        "bench": "newbench"}})
    assert unmarked == ["train"]
    assert page.index("<!-- bench:train -->") < page.index("unmarked figures")
    assert page.rstrip().endswith("<!-- /bench:newbench -->") and "## newbench" in page
