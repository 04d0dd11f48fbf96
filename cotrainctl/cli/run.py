"""``cotrainctl validate``, ``run`` and ``schema``: from a recipe file to a finished sweep."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape
from rich.table import Table

from cotrainctl.cli.common import EXIT_USAGE, err, out
from cotrainctl.errors import RecipeError, UsageError

if TYPE_CHECKING:  # imported where used: --help and completion do without them
    from cotrainctl.plan.builder import Plan
    from cotrainctl.recipe.loader import LoadedRecipe

RecipeArg = Annotated[Path, typer.Argument(help="Recipe YAML file.", show_default=False)]
OverridesArg = Annotated[list[str] | None, typer.Argument(
    help="Overrides of recipe fields, e.g. train.steps=500 eval.trials=20.", show_default=False)]
#: every command with ``store: StoreOpt`` also gets ``--artifacts DIR`` beside it
#: (``cli.common.add_artifacts_option``): the folder of a database URL store's files
StoreOpt = Annotated[str | None, typer.Option(
    "--store", help="Store folder, or a database URL such as "
    "postgresql+psycopg://user@host/cotrain (default: ./store).")]
#: the guard of the commands that delete or overwrite (``store.guards.EMPTY_STORE_FLAG``)
EmptyStoreOkOpt = Annotated[bool, typer.Option(
    "--i-know-the-store-is-empty",
    help="Act although the database has no sweeps while the folder holds outputs.")]


def plan_recipe(loaded: LoadedRecipe, *, require_data: bool = False) -> Plan:
    """Expand and plan a recipe; every scenario and shift it names must exist. Imported dataset
    folders must exist too when ``require_data`` (``run``); otherwise a missing one is a warning
    (``validate``, ``--dry-run``)."""
    from cotrainctl.api import plan_loaded

    plan, warnings = plan_loaded(loaded, require_data=require_data)
    print_warnings(warnings)
    return plan


def print_warnings(lines: list[str]) -> None:
    for line in lines:
        err.print(f"warning: {line}", markup=False, highlight=False)


def print_plan(plan: Plan, *, cells: bool = True, limit: int = 40) -> None:
    """The dry-run view: cells, task counts per kind, what is shared, dataset prefix views."""
    from cotrainctl.plan.builder import PLANNER_SECONDS_PER_DEMO, shared_by_kind

    out.print(f"[bold]sweep[/] {escape(plan.name)}: {len(plan.cells)} cells, "
              f"{len(plan.tasks)} tasks")
    if cells and plan.cells:
        table = Table("cell", "|D_T|", "|D_S|", "α", "strategy", "seed", "other axes",
                      title="cells", title_justify="left")
        for cell in plan.cells[:limit]:
            c = cell.coords
            if c is None:
                continue
            alpha = f"{c.alpha:.3g}" + (" (natural)" if c.alpha_label == "natural" else "")
            other = {k: v for k, v in c.axes.items() if k not in (
                "datasets.target.demos", "datasets.sim.demos", "train.alpha", "train.seed")}
            table.add_row(str(cell.index), str(c.target_demos), str(c.sim_demos), alpha,
                          escape(str(c.strategy)), str(c.seed),
                          escape(", ".join(f"{k}={v}" for k, v in other.items())))
        if len(plan.cells) > limit:
            table.add_row("…", f"{len(plan.cells) - limit} more", "", "", "", "", "")
        out.print(table)
    counts, requests, shared = plan.counts(), plan.requests(), shared_by_kind(plan)
    table = Table("kind", "tasks", "asked for", "shared tasks (users)", title="task graph",
                  title_justify="left")
    for kind in sorted(counts):
        n_shared, served = shared.get(kind, (0, 0))
        table.add_row(kind, str(counts[kind]), str(requests.get(kind, 0)),
                      f"{n_shared} ({served})" if n_shared else "0")
    out.print(table)
    if plan.generators:
        table = Table("generator", "shards", "views (first N episodes)", title="datasets",
                      title_justify="left")
        for gen in plan.generators.values():
            views = ", ".join(str(v) for v in gen["views"])
            table.add_row(escape(gen["label"]), str(gen["shards"]),
                          views + ("  (prefixes of one generation)" if len(gen["views"]) > 1
                                   else ""))
        out.print(table)
    rendered = plan.rendered()
    if rendered:
        episodes = sum(rendered.values())
        out.print(f"re-rendered from stored states instead of planned: {episodes} episodes of "
                  f"{len(rendered)} dataset(s), ≈ {plan.planner_seconds_saved() / 3600:.1f} "
                  f"planner-hours saved ({PLANNER_SECONDS_PER_DEMO} s per demo)",
                  markup=False, highlight=False)


def plan_json(plan: Plan, forecast: dict[str, object]) -> dict[str, object]:
    """``run --dry-run --json``: the cells, task counts by kind and the cost forecast."""

    def plain(value: object) -> object:
        if isinstance(value, dict):
            return {str(k): plain(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return value if value is None or isinstance(value, (bool, int, float, str)) \
            else str(value)

    return {"name": plan.name,
            "cells": [{"cell": cell.index, **plain(cell.coords.to_json() if cell.coords else {})}  # type: ignore[dict-item]
                      for cell in plan.cells],
            "tasks": dict(sorted(plan.counts().items())), "forecast": forecast}


def validate(recipe: RecipeArg, overrides: Annotated[list[str] | None, typer.Argument(
                 help="More recipe files, then overrides applied to each, e.g. "
                      "b.yaml train.steps=500.", show_default=False)] = None,
             json_out: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")]
             = False) -> None:
    """Check recipes: YAML, schema, sweep axes, the scenarios they name, the task graph.

    Touches no store. Several recipe files are checked one after another, with the same
    overrides. Bad input: one line per problem (file:line: field: message, got value), exit
    code 2 after every file was checked.
    """
    from cotrainctl.recipe.loader import is_override, load_recipe

    extra = [item for item in overrides or [] if not is_override(item)]
    settings = [item for item in overrides or [] if is_override(item)]
    failed: list[str] = []
    summaries = []
    for path in [recipe, *map(Path, extra)]:
        try:
            plan = plan_recipe(load_recipe(path, settings))
        except RecipeError as exc:
            if not extra:
                raise
            err.print(f"error: {path}:\n{exc}", markup=False, highlight=False)
            failed.append(str(path))
            continue
        summaries.append({"recipe": str(path), "name": plan.name, "cells": len(plan.cells),
                          "tasks": dict(plan.counts())})
        if not json_out:
            out.print(f"ok {path}: sweep {plan.name}, {len(plan.cells)} cells, "
                      f"{len(plan.tasks)} tasks ("
                      + ", ".join(f"{n} {k}" for k, n in sorted(plan.counts().items()))
                      + ")", markup=False, highlight=False)
    if json_out:
        out.print_json(json.dumps(summaries[0] if not extra else summaries))
    if failed:
        raise UsageError(f"{len(failed)} of {len(extra) + 1} recipes have problems: "
                         + ", ".join(failed))


def run(recipe: Annotated[Path | None, typer.Argument(
            help="Recipe YAML file.", show_default=False)] = None,
        overrides: OverridesArg = None,
        runner: Annotated[Path | None, typer.Option(
            "--runner",
            help="Runner profile (default: runners/local.yaml if present, else local).")]
        = None,
        store: StoreOpt = None,
        dry_run: Annotated[bool, typer.Option(
            "--dry-run", help="Print cells and task graph, then exit.")] = False,
        as_json: Annotated[bool, typer.Option(
            "--json", help="With --dry-run: print one JSON object instead: name, cells "
            "(each with cell and its coordinates: target_demos, sim_demos, alpha, "
            "alpha_label, strategy, seed, axes, …), tasks (counts by kind) and forecast "
            "(as cost --json prints it).")] = False,
        resume: Annotated[str | None, typer.Option(
            "--resume", help="Resume a recorded sweep by name (no recipe needed).")] = None,
        tracker: Annotated[list[str] | None, typer.Option(
            "--tracker", help="Experiment tracker the trainings also log to: tensorboard, "
            "mlflow or wandb (repeat it, or a,b; 'none' for none). Default: "
            "$COTRAINCTL_TRACKERS, else the runner profile's trackers. Files go to each "
            "training's work folder; task ids do not change. See docs/tracking.md.",
            show_default=False)] = None,
        ) -> None:
    """Plan a recipe, record it in the store, run its tasks; resume-safe.

    Running the same recipe again skips finished tasks and continues interrupted ones from
    their checkpoints. Exit codes: 0 all succeeded, 1 a task failed, 2 bad input (nothing
    is written), 4 the store stayed locked or its disk full (work stopped; run again to
    resume), 130 interrupted (Ctrl-C).

    Experiment trackers (--tracker tensorboard, mlflow, wandb) are checked first: an
    unknown name or a tracker whose package is not installed is exit code 2 before
    anything runs, as is a $COTRAINCTL_MALLOC or $COTRAINCTL_TUNING that is none of its values.
    """
    from cotrainctl.api import check_run_environment, run_sweep, run_trackers
    from cotrainctl.cli.execution import execute_plan
    from cotrainctl.recipe.loader import load_recipe_text
    from cotrainctl.store.db import Store

    if (recipe is None) == (resume is None):
        raise UsageError("give a RECIPE file or --resume SWEEP (one of them)")
    if as_json and not dry_run:
        raise UsageError("<command line>: --json goes with --dry-run")
    if tracker:
        run_trackers(tracker)  # refused before the store is read
    check_run_environment()  # what the trainings read from the environment: refused here
    source: Path | LoadedRecipe
    settings = list(overrides or [])
    if recipe is not None:
        source = recipe
    else:
        from cotrainctl.store.queries import find_sweep

        db = Store.open(store, create=False)
        with db.session(readonly=True) as session:
            sweep = find_sweep(session, str(resume))
            text, recipe_path, saved = sweep.recipe_text, sweep.recipe_path, sweep.overrides
        # the recorded text again, with the recorded overrides and then the new ones
        source = load_recipe_text(text, recipe_path or str(resume))
        settings = [*saved, *settings]
    if dry_run:
        from cotrainctl.cli.cost import plan_forecast, print_forecast

        outcome = run_sweep(source, overrides=settings, dry_run=True, trackers=tracker)
        print_warnings(outcome.warnings)
        if as_json:
            from cotrainctl.cli.common import print_json
            from cotrainctl.cli.cost import check_gpu_slots, forecast_json

            forecast = plan_forecast(outcome.plan, store, runner)
            print_json(plan_json(outcome.plan, forecast_json(*forecast)))
            check_gpu_slots(forecast[0])
            raise typer.Exit(0)
        print_plan(outcome.plan)
        print_forecast(*plan_forecast(outcome.plan, store, runner))
        raise typer.Exit(0)
    code = execute_plan(source, overrides=settings, runner_path=runner,
                        store_location=store, trackers=tracker)
    raise typer.Exit(code)


def schema(output: Annotated[Path | None, typer.Option(
               "-o", "--output", help="Write the JSON Schema here (default: stdout).")] = None,
           docs: Annotated[Path | None, typer.Option(
               "--docs", help="Also write the Markdown recipe reference here.")] = None,
           ) -> None:
    """Write the recipe JSON Schema (for editor autocompletion) and the recipe reference."""
    from cotrainctl.recipe.schema import recipe_json_schema, recipe_reference_markdown

    text = json.dumps(recipe_json_schema(), indent=2) + "\n"
    if output is None:
        typer.echo(text, nl=False)
    else:
        output.write_text(text)
        err.print(f"wrote {output}")
    if docs is not None:
        docs.write_text(recipe_reference_markdown())
        err.print(f"wrote {docs}")


def register(app: typer.Typer) -> None:
    app.command()(validate)
    app.command()(run)
    app.command()(schema)


__all__ = ["register", "plan_recipe", "print_plan", "plan_json", "EXIT_USAGE"]
