"""``cotrainctl tune``: measure this machine's kernel choices once, outside any training."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from cotrainctl.cli.common import err, out
from cotrainctl.errors import UsageError

if TYPE_CHECKING:  # imported where used: --help and completion do without them
    from rich.progress import TaskID

    from cotrainctl.tasks.tuning_targets import TuningResult, TuningTarget

PRESET_NAMES = ("tiny", "small", "paper")
OBSERVATIONS = ("state", "pixels")


def _targets(recipes: list[Path], presets: list[str], observations: list[str],
             batch_sizes: list[int], device: str) -> list[TuningTarget]:
    from cotrainctl.tasks.tuning_targets import plan_targets, preset_targets

    if not recipes:
        return preset_targets(presets, observations, batch_sizes, device)
    from cotrainctl.cli.run import plan_recipe
    from cotrainctl.recipe.loader import load_recipe

    targets: list[TuningTarget] = []
    for path in recipes:
        plan = plan_recipe(load_recipe(path))
        found, skipped = plan_targets((spec.kind, spec.params) for spec in plan.tasks.values())
        for line in skipped:
            err.print(f"warning: {path}: not tuned: {line}", markup=False, highlight=False)
        targets += [t for t in found if t not in targets]
    return targets


def _tune_all(targets: list[TuningTarget]) -> list[TuningResult]:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from cotrainctl.tasks.tuning_targets import tune_target

    results = []
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("shapes"), TimeElapsedColumn())
    with Progress(*columns, console=err) as bar:
        for target in targets:
            task = bar.add_task(target.label, total=None)

            def advance(done: int, total: int, task: TaskID = task) -> None:
                bar.update(task, completed=done, total=total)

            result = tune_target(target, advance)
            if result.skipped:
                bar.update(task, description=f"{target.label} (not tuned)", total=1,
                           completed=1)
            results.append(result)
    return results


def _entries(cache: Path) -> int:
    """How many choices the cache file holds (0 when absent or unreadable)."""
    import json

    try:
        data = json.loads(cache.read_text())
    except (OSError, ValueError):
        return 0
    return len(data) if isinstance(data, dict) else 0


def _print(results: list[TuningResult], cache: Path, before: int) -> None:
    from rich.markup import escape
    from rich.table import Table

    table = Table("policy", "tunable layers", "choices", "seconds", title="kernel choices",
                  title_justify="left")
    for result in results:
        if result.skipped:
            table.add_row(escape(result.target.label), "-", f"not tuned: {escape(result.skipped)}",
                          "")
            continue
        counts: dict[str, int] = {}
        for choice in result.choices.values():
            counts[choice] = counts.get(choice, 0) + 1
        summary = ", ".join(f"{name} {n}" for name, n in sorted(counts.items()))
        table.add_row(escape(result.target.label), str(len(result.choices)), summary,
                      f"{result.seconds:.1f}")
    out.print(table)
    after = _entries(cache)
    if after > before:
        out.print(f"{after - before} measured choices written to {escape(str(cache))} "
                  f"({after} in all)", soft_wrap=True)
    else:
        out.print(f"nothing new to write: {escape(str(cache))} holds {after} measured choices "
                  "(shapes under the size worth timing take a fixed rule)", soft_wrap=True)


def tune(
    recipes: Annotated[list[Path] | None, typer.Option(
        "--recipe", "-r", help="A recipe whose trainings to tune for (repeatable; default: the "
                               "presets).", show_default=False)] = None,
    presets: Annotated[list[str] | None, typer.Option(
        "--preset", help="Without --recipe: a preset to tune (repeatable; default: tiny, small "
                         "and paper).", show_default=False)] = None,
    observations: Annotated[list[str] | None, typer.Option(
        "--observations", help="Without --recipe: state or pixels (repeatable; default: "
                               "both).", show_default=False)] = None,
    batch_sizes: Annotated[list[int] | None, typer.Option(
        "--batch-size", help="Without --recipe: a training batch size (repeatable; default: 64 "
                             "and 128).", show_default=False)] = None,
    device: Annotated[str, typer.Option(help="Without --recipe: cpu, cuda or auto.")] = "cpu",
) -> None:
    """Measure the fastest kernels of the policies of recipes (or of the presets) once on this
    machine, and write them to the tuning cache that trainings read.

    Each policy is tuned as its training runs it: at its batch size, on the threads its task
    asks for (one for a state policy, two for a pixel policy) and on its device; every layer
    shape big enough to matter is timed, with no time limit. A training on this machine then
    finds its kernel choices in the cache and starts without timing anything, and with
    COTRAINCTL_TUNING=defaults no training ever times: shapes missing from the cache get a
    fixed rule by shape.

    The cache is ~/.cache/cotrainctl/tuning.json ($COTRAINCTL_TUNING_CACHE names another
    file), keyed by the torch version and the CPU model. Shapes it already holds are not
    measured again: delete the file to measure again.
    """
    from cotrainctl.policy import tuning

    cache = tuning.cache_path()
    if cache is None:
        raise UsageError(f"${tuning.CACHE_ENV} is empty: there is no tuning cache to write "
                         "(unset it, or name a file)")
    chosen_presets = list(presets or PRESET_NAMES)
    chosen_observations = list(observations or OBSERVATIONS)
    for name, values, allowed in (("--preset", chosen_presets, PRESET_NAMES),
                                  ("--observations", chosen_observations, OBSERVATIONS)):
        bad = [v for v in values if v not in allowed]
        if bad:
            raise UsageError(f"{name} must be one of {', '.join(allowed)}; got "
                             f"{', '.join(repr(v) for v in bad)}")
    if device not in ("cpu", "cuda", "auto"):
        raise UsageError(f"--device must be one of cpu, cuda, auto; got {device!r}")
    if any(b <= 0 for b in batch_sizes or []):
        raise UsageError(f"--batch-size must be positive; got {batch_sizes}")
    targets = _targets(list(recipes or []), chosen_presets, chosen_observations,
                       list(batch_sizes or [64, 128]), device)
    if not targets:
        raise UsageError("nothing to tune: the recipes train no policy whose shapes are known "
                         "before it runs")
    before = _entries(cache)
    _print(_tune_all(targets), cache, before)


def register(app: typer.Typer) -> None:
    app.command("tune")(tune)
