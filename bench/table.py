"""Gather ``bench/results/*.json`` (written by each bench's ``emit``) into ``docs/benchmarks.md``.

    python bench/table.py            # after running the benches; ``make bench`` does both

Only the generated part of each bench's section changes: the lines between
``<!-- bench:<name> -->`` and ``<!-- /bench:<name> -->`` (the machine line, the table and the
bench's notes). Everything else on the page — the readings written by hand below a table, the
sections of benches whose results are not in ``bench/results`` this time — is kept as it is. A
bench whose section has no markers yet gets its marked block right under its heading (the
older text stays below it, and the script names the section, so that a stale figure is removed
by hand); a bench without a section gets one at the end.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, RESULTS_DIR, Row, machine_line, table  # noqa: E402

HEADER = """# Benchmarks

Each bench measures its subject and a reference **in the same run** (a plain-torch replica for
training, raw Drake for rendering, K = 1 for evaluation, a no-op baseline for scheduling …), so
each ratio holds for the machine and load it was measured on; the absolute figures do not
travel. Refresh this page with `make bench` (runs every `bench/bench_*.py`, then
`python bench/table.py`, which rewrites only the marked figures of each section). "× better"
is above 1 when cotrainctl beats its reference.
"""


def block(data: dict) -> str:
    """The generated part of one bench's section: machine line, table, notes."""
    rows = [Row(**{k: v for k, v in r.items() if k != "ratio"}) for r in data["rows"]]
    parts = [f"Measured {machine_line(data['machine'])}.\n", table(rows) + "\n"]
    if data.get("notes"):
        parts.append(data["notes"].strip() + "\n")
    return "\n".join(parts)


def _marked(name: str, text: str) -> str:
    return f"<!-- bench:{name} -->\n{text.rstrip()}\n<!-- /bench:{name} -->\n"


def update(page: str, results: dict[str, dict]) -> tuple[str, list[str]]:
    """``page`` with the generated block of every bench in ``results`` (name → its JSON)
    replaced or added; the names of sections that kept older unmarked text below a new block.
    """
    page = page if page.strip() else HEADER
    unmarked = []
    for name, data in sorted(results.items()):
        new = _marked(name, block(data))
        span = re.compile(rf"<!-- bench:{re.escape(name)} -->\n.*?<!-- /bench:{re.escape(name)} "
                          r"-->\n", re.S)
        found = span.search(page)
        if found:
            page = page[:found.start()] + new + page[found.end():]
            continue
        heading = re.compile(rf"^## {re.escape(name)}[ \t]*\n", re.M).search(page)
        if heading is None:
            page = page.rstrip("\n") + f"\n\n## {name}\n\n{new}"
        else:
            at = heading.end()
            page = page[:at] + "\n" + new + page[at:]
            unmarked.append(name)
    return page, unmarked


def main() -> None:
    out = REPO / "docs" / "benchmarks.md"
    results = {}
    for path in sorted(RESULTS_DIR.glob("*.json")):
        data = json.loads(path.read_text())
        results[str(data["bench"])] = data
    page, unmarked = update(out.read_text() if out.exists() else "", results)
    out.write_text(page)
    print(f"wrote {out}: {len(results)} benches' figures")
    for name in unmarked:
        print(f"  section '{name}': new figures above its older text; remove what is stale")


if __name__ == "__main__":
    main()
