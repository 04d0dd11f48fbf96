"""Planning bench: ``validate`` (expand + plan) and the ``--dry-run`` cost forecast, 3k to 100k cells.

    python bench/bench_plan.py            # from any folder; writes bench/results/plan.json
    python bench/bench_plan.py --quick    # 3k and 30k cells only

The recipe is ``recipes/quickstart.yaml`` (7 cells per training seed: 3 |D_S| × 2 cotrained α
and one target-only cell) with its ``seed`` axis widened to reach ~3k, ~30k and ~100k cells
(two tasks per cell: ``train`` and ``eval``; the datasets are shared). Each size is timed once,
in this process, after an untimed one-seed warm-up:

* validate: load the recipe text, expand its cells, check their references, build the plan
  (``cotrainctl.api.plan_loaded``, what ``cotrainctl validate`` runs);
* forecast: the ``--dry-run`` / ``cotrainctl cost`` forecast of that plan
  (``cotrainctl.cli.cost.plan_forecast``: no store, so the kinds' priors; the default runner
  profile's slots): per-task estimates and the list schedule.

The reference of each row is the same step at ~3k cells, per 1,000 tasks: "× better" near 1
means the step is linear in tasks (the list schedule used to be quadratic: 27 s at 3k cells,
over 240 s at 30k). The machine's load average is printed before and after: on the shared
2-core development machine the absolute seconds do not travel, the ratios do.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
from _common import REPO, Row, emit  # noqa: E402

from cotrainctl.api import plan_loaded  # noqa: E402
from cotrainctl.cli.cost import plan_forecast  # noqa: E402
from cotrainctl.recipe.loader import load_recipe_text  # noqa: E402

RECIPE = REPO / "recipes" / "quickstart.yaml"
CELLS_PER_SEED = 7  # quickstart: 3 sim dataset sizes × 2 cotrained α, and α = 1 once
SIZES = (3_000, 30_000, 100_000)  # cells (rounded down to whole seeds)


def recipe_text(cells: int) -> str:
    """quickstart.yaml with its ``seed`` axis as ``[0, …]``: ``cells`` cells, rounded down."""
    seeds = cells // CELLS_PER_SEED
    text = RECIPE.read_text()
    axis = "  seed: [0, 1]\n"
    assert axis in text, "recipes/quickstart.yaml changed its sweep: update bench_plan.py"
    return text.replace("name: quickstart", f"name: bench-plan-{seeds}").replace(
        axis, f"  seed: [{', '.join(map(str, range(seeds)))}]\n")


def measure(cells: int, scratch: Path) -> dict[str, float]:
    start = time.perf_counter()
    loaded = load_recipe_text(recipe_text(cells), "bench-plan.yaml")
    plan, _ = plan_loaded(loaded)
    validate_s = time.perf_counter() - start
    expected = cells // CELLS_PER_SEED * CELLS_PER_SEED
    assert len(plan.cells) == expected, f"planned {len(plan.cells)} cells, meant {expected}"
    start = time.perf_counter()
    result, _ = plan_forecast(plan, str(scratch / "no-store"), None)
    forecast_s = time.perf_counter() - start
    assert result.remaining == len(plan.tasks)
    return {"cells": len(plan.cells), "tasks": len(plan.tasks), "validate_s": validate_s,
            "forecast_s": forecast_s, "wall_h": result.wall_s / 3600}


def main() -> None:
    sizes = SIZES[:2] if "--quick" in sys.argv[1:] else SIZES
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-plan-") as scratch:
        measure(CELLS_PER_SEED, Path(scratch))  # untimed: imports the kinds and the runner
        found = [measure(cells, Path(scratch)) for cells in sizes]
    load_after = os.getloadavg()
    print("| cells | tasks | validate s | validate s/1k tasks | forecast s "
          "| forecast s/1k tasks | forecast wall h |")
    print("|---|---|---|---|---|---|---|")
    for m in found:
        k = m["tasks"] / 1000
        print(f"| {m['cells']:,} | {m['tasks']:,} | {m['validate_s']:.2f} | "
              f"{m['validate_s'] / k:.4f} | {m['forecast_s']:.2f} | {m['forecast_s'] / k:.4f} "
              f"| {m['wall_h']:,.1f} |")
    base, last = found[0], found[-1]
    rows = []
    for step in ("validate", "forecast"):
        ref = base[f"{step}_s"] / base["tasks"] * 1000
        for m in found[1:]:
            rows.append(Row(f"{step}, {m['cells']:,} cells ({m['tasks']:,} tasks)",
                            f"the same at {base['cells']:,} cells", ref,
                            m[f"{step}_s"] / m["tasks"] * 1000, "s/1k tasks",
                            higher_is_better=False))
    ratios = {step: (last[f"{step}_s"] / last["tasks"]) / (base[f"{step}_s"] / base["tasks"])
              for step in ("validate", "forecast")}
    loads = " → ".join("/".join(f"{x:.2f}" for x in load) for load in (load_before, load_after))
    emit("plan", rows, notes=(
        f"per-task time at {last['cells']:,} cells / at {base['cells']:,} cells (1 = linear): "
        f"validate {ratios['validate']:.2f}, forecast {ratios['forecast']:.2f}; load average "
        f"(1/5/15 min) before → after: {loads}"))


if __name__ == "__main__":
    main()
