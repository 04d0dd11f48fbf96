"""Gather ``bench/results/*.json`` (written by each bench's ``emit``) into ``docs/benchmarks.md``.

    python bench/table.py            # after running the benches; ``make bench`` does both
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, RESULTS_DIR, Row, machine_line, table  # noqa: E402

HEADER = """# Benchmarks

Each bench measures its subject and a reference **in the same run** (a plain-torch replica for
training, raw Drake for rendering, K = 1 for evaluation, a no-op baseline for scheduling …), so
each ratio holds for the machine and load it was measured on; the absolute figures do not
travel. Refresh this page with `make bench` (runs every `bench/bench_*.py`, then
`python bench/table.py`). "× better" is above 1 when cotrainctl beats its reference.
"""


def render(results_dir: Path = RESULTS_DIR) -> str:
    parts = [HEADER]
    for path in sorted(results_dir.glob("*.json")):
        data = json.loads(path.read_text())
        rows = [Row(**{k: v for k, v in r.items() if k != "ratio"}) for r in data["rows"]]
        parts.append(f"## {data['bench']}\n\nMeasured {machine_line(data['machine'])}.\n")
        parts.append(table(rows) + "\n")
        if data.get("notes"):
            parts.append(data["notes"].strip() + "\n")
    return "\n".join(parts)


def main() -> None:
    out = REPO / "docs" / "benchmarks.md"
    out.write_text(render())
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
