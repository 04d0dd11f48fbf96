"""``cotrainctl cost``: what a recipe still costs, from the task times measured in the store."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from cotrainctl.cli.common import out, print_json
from cotrainctl.cli.run import OverridesArg, RecipeArg, StoreOpt, plan_recipe
from cotrainctl.errors import UsageError

if TYPE_CHECKING:  # imported where used: --help and completion do without them
    from cotrainctl.plan.builder import Plan
    from cotrainctl.plan.cost import Forecast

RunnerOpt = Annotated[Path | None, typer.Option(
    "--runner", help="Runner profile whose slots the wall time is scheduled on (default: "
                     "runners/local.yaml if present, else local).")]


def _hours(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def plan_forecast(plan: Plan, store: str | None, runner: Path | None) -> tuple[Forecast, str]:
    """The plan's forecast on ``runner``'s slots and a line saying what it was fitted on.

    Reads the store if it exists (never creates or changes it); without one, every rate is the
    task kinds' prior.
    """
    from cotrainctl.plan.cost import fit_rates, forecast
    from cotrainctl.runners.profile import load_runner
    from cotrainctl.store.db import DB_FILE, DEFAULT_STORE, Store

    rates, done, source = {}, set(), "no store yet: every figure is a prior"
    text = str(store) if store is not None else str(DEFAULT_STORE)
    root = Path(text)  # a folder store that does not exist yet: its folder
    db = None
    if "://" in text or (root / DB_FILE).is_file():
        from cotrainctl.errors import NoStoreError

        try:
            db = Store.open(store, migrate=False, create=False)
        except NoStoreError:
            db = None  # a URL store not made yet: priors only, and nothing is created
    if db is not None:
        from cotrainctl.store.timings import finished_timings, succeeded_ids

        try:
            root = db.layout.root
            with db.session(readonly=True) as session:
                timings = finished_timings(session)
                done = succeeded_ids(session, list(plan.tasks))
        finally:
            db.dispose()
        rates = fit_rates(timings)
        source = (f"fitted on {len(timings)} finished task(s) of the store; "
                  f"{len(done)} of this plan's tasks are done")
    runner_obj, _ = load_runner(runner, root.resolve())
    try:
        capacity = runner_obj.capacity()
        overrides = getattr(getattr(runner_obj, "profile", None), "overrides", {}) or {}
    finally:
        runner_obj.close()
    return forecast(plan, done, rates, capacity, overrides), source


#: the keys of ``cost --json`` (documented in the command's help)
COST_JSON_HELP = (
    "Print one JSON object instead: remaining (tasks), cpu_hours, gpu_hours, wall_s, "
    "capacity {cpus, gpus}, source (what the speeds were fitted on), and rows, one per kind: "
    "kind, remaining, done, median_s (seconds a remaining task takes, median), measured "
    "(remaining tasks with a measured speed), cpu_hours, gpu_hours.")


def forecast_json(result: Forecast, source: str) -> dict[str, object]:
    """The forecast as plain numbers and strings (``cost --json``)."""
    return {
        "remaining": result.remaining,
        "cpu_hours": result.cpu_hours,
        "gpu_hours": result.gpu_hours,
        "wall_s": result.wall_s,
        "capacity": {"cpus": result.capacity.cpus, "gpus": result.capacity.gpus},
        "source": source,
        "rows": [{"kind": row.kind, "remaining": row.remaining, "done": row.done,
                  "median_s": row.median_s, "measured": row.measured,
                  "cpu_hours": row.cpu_hours, "gpu_hours": row.gpu_hours}
                 for row in result.rows],
    }


def check_gpu_slots(result: Forecast) -> None:
    if result.gpu_hours > 0 and result.capacity.gpus == 0:
        kinds = ", ".join(row.kind for row in result.rows if row.gpu_hours > 0)
        raise UsageError(
            f"<command line>: this recipe's {kinds} tasks ask for a GPU (train.device / "
            "eval.device: cuda) and the runner has no GPU slots, so they cannot run there; "
            "give a runner with GPUs (--runner runners/slurm.yaml on a cluster) or run on the "
            "CPU with train.device=cpu eval.device=cpu")


def print_forecast(result: Forecast, source: str) -> None:
    table = Table("kind", "left", "done", "each (median)", "measured", "CPU-h", "GPU-h",
                  title="cost forecast", title_justify="left")
    for row in result.rows:
        measured = f"{row.measured}/{row.remaining}" if row.remaining else "-"
        table.add_row(row.kind, str(row.remaining), str(row.done),
                      _hours(row.median_s) if row.remaining else "-", measured,
                      f"{row.cpu_hours:.2f}", f"{row.gpu_hours:.2f}")
    out.print(table)
    slots = f"{result.capacity.cpus} cpus, {result.capacity.gpus} gpus"
    if result.capacity.cpus >= 10**5:
        slots = "unbounded slots (a cluster): the wall time is the longest dependency chain"
    out.print(f"remaining: {result.remaining} tasks, {result.cpu_hours:.2f} CPU-h, "
              f"{result.gpu_hours:.2f} GPU-h; wall time ≈ {_hours(result.wall_s)} on "
              f"{slots}", markup=False, highlight=False)
    out.print(f"({source}; 'measured' counts the remaining tasks whose speed the store has "
              "measured, the rest use the kind's prior)", markup=False, highlight=False)
    check_gpu_slots(result)


def cost(recipe: RecipeArg, overrides: OverridesArg = None, runner: RunnerOpt = None,
         store: StoreOpt = None,
         as_json: Annotated[bool, typer.Option("--json", help=COST_JSON_HELP)] = False,
         ) -> None:
    """Forecast what a recipe still costs: CPU- and GPU-hours per kind and the wall time.

    Task speeds are fitted from the tasks this store already finished (per kind and per
    preset, observations, device, …); kinds or settings it has not run yet use priors.
    Tasks the store holds as succeeded cost nothing. Reads the store, never changes it.
    Exit code 2 when GPU tasks meet a runner without GPU slots (with --json: after the
    document).
    """
    from cotrainctl.recipe.loader import load_recipe

    plan = plan_recipe(load_recipe(recipe, overrides or []))
    result, source = plan_forecast(plan, store, runner)
    if as_json:
        print_json(forecast_json(result, source))
        check_gpu_slots(result)
        return
    print_forecast(result, source)


def register(app: typer.Typer) -> None:
    app.command()(cost)
