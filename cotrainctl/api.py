"""The library entry point: run a recipe's sweep to completion, from Python.

    from cotrainctl import run_sweep

    outcome = run_sweep("recipes/quick.yaml", store="store", overrides=["train.steps=200"])
    print(outcome.counts, outcome.exit_code)

    from cotrainctl.api import results

    frame = results("quick", store="store")    # pandas.DataFrame: `cotrainctl results`' table

:func:`run_sweep` does what ``cotrainctl run`` does — expand and check the recipe, plan it,
record the plan in the store, run its tasks on the runner a profile names, follow them to the
end — and returns a :class:`SweepOutcome` instead of printing. The command line is a thin
layer over it (``cli/run.py`` parses, ``cli/execution.py`` draws progress and prints the
outcome). Bad input raises the project's errors (:class:`~cotrainctl.errors.RecipeError`,
:class:`~cotrainctl.errors.UsageError`) before anything is written.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas

    from cotrainctl.plan.builder import Plan
    from cotrainctl.recipe.loader import LoadedRecipe
    from cotrainctl.recipe.models import Recipe
    from cotrainctl.runners.base import Runner
    from cotrainctl.runners.coordinator import Coordinator
    from cotrainctl.store.db import Store


@dataclass(frozen=True)
class SweepStart:
    """What is about to run: told to :meth:`SweepProgress.started` once the plan is recorded."""

    name: str
    cells: int
    tasks: int
    new_tasks: int
    store_url: str


class SweepProgress:
    """Hooks :func:`run_sweep` calls while it runs; this base class ignores them all.

    ``started`` once the plan is recorded, ``changed`` after every scheduler round (and once
    more with ``final=True``), ``finished`` at the end whatever happened (also on errors).
    """

    def started(self, start: SweepStart) -> None:
        """The plan is recorded; tasks start next."""

    def changed(self, coordinator: Coordinator, *, final: bool = False) -> None:
        """A scheduler round ended (``coordinator.events`` holds what happened so far)."""

    def finished(self) -> None:
        """The run is over (successfully or not)."""


@dataclass
class SweepOutcome:
    """How a sweep run ended. ``exit_code`` is what ``cotrainctl run`` exits with."""

    name: str
    plan: Plan
    #: tasks of the plan that were new to the store (0 for a dry run)
    new_tasks: int = 0
    #: task state → number of tasks, over the tasks the run followed ({} for a dry run)
    counts: dict[str, int] = field(default_factory=dict)
    interrupted: bool = False
    #: why the run stopped because the store stayed unwritable (None: it did not)
    store_error: str | None = None
    #: how long the coordinator waited out an unwritable store before it stopped
    store_patience_s: float = 0.0
    #: the coordinator's log of transitions (started, succeeded, will retry, …)
    events: list[str] = field(default_factory=list)
    dry_run: bool = False
    store_url: str = ""
    #: recipe problems that did not stop a dry run (missing imported datasets)
    warnings: list[str] = field(default_factory=list)
    exit_code: int = 0

    @property
    def task_ids(self) -> list[str]:
        """The plan's task ids, in plan order."""
        return list(self.plan.tasks)


def plan_loaded(loaded: LoadedRecipe, *, require_data: bool = False) -> tuple[Plan, list[str]]:
    """Expand and plan a loaded recipe; every scenario and shift it names must exist.

    Imported dataset folders must exist when ``require_data`` (a real run); otherwise a missing
    one is returned as a warning line. Raises :class:`RecipeError` on a problem.
    """
    from cotrainctl.errors import RecipeError
    from cotrainctl.plan.builder import build_plan
    from cotrainctl.recipe.grid import expand
    from cotrainctl.recipe.references import check_references, missing_datasets

    cells = expand(loaded.recipe, loaded.source)
    check_references(cells, loaded.source)
    missing = missing_datasets(cells, loaded.source)
    if missing and require_data:
        raise RecipeError(missing)
    return build_plan(loaded.recipe, cells), list(missing)


def load(recipe: str | Path | Recipe | LoadedRecipe, overrides: Sequence[str] = ()
         ) -> tuple[LoadedRecipe, str]:
    """(the loaded recipe, the path recorded for it) from a file, a model or a loaded recipe.

    A :class:`Recipe` model is written out as YAML (what the store keeps to resume it) and
    loaded back, so it gets the same checks and source map as a file. A :class:`LoadedRecipe`
    is read again from its text with ``overrides`` (the ones it was loaded with are not kept:
    the store records the text and the overrides apart).
    """
    from cotrainctl.recipe.loader import LoadedRecipe, load_recipe, load_recipe_text
    from cotrainctl.recipe.models import Recipe

    if isinstance(recipe, LoadedRecipe):  # re-read from its text: ``overrides`` are recorded
        return load_recipe_text(recipe.text, recipe.source.file, list(overrides)), \
            recipe.source.file
    if isinstance(recipe, Recipe):
        import yaml

        text = yaml.safe_dump(recipe.model_dump(mode="json", exclude_unset=True),
                              sort_keys=False)
        return load_recipe_text(text, f"<recipe {recipe.name}>", list(overrides)), ""
    return load_recipe(Path(recipe), list(overrides)), str(recipe)


def _open_store(store: str | Path | Store | None) -> tuple[Store, Path]:
    from cotrainctl.store.db import Store

    if isinstance(store, Store):
        return store, store.layout.root
    opened = Store.open(store)
    return opened, opened.layout.root


def _refuse_gpu_tasks_without_gpus(plan: Plan, runner: Runner) -> None:
    """A plan whose tasks ask for a GPU on a runner with no GPU slots would fail every such
    task after its inputs were made: refuse it before anything starts."""
    from cotrainctl.errors import UsageError
    from cotrainctl.runners.profile import resources_for
    from cotrainctl.tasks.registry import get_kind

    if runner.capacity().gpus > 0:
        return
    overrides = getattr(getattr(runner, "profile", None), "overrides", {}) or {}
    wanting: dict[str, int] = {}
    for spec in plan.tasks.values():
        kind = get_kind(spec.kind)
        wanted = resources_for(spec.kind, kind.resources(kind.Params.model_validate(spec.params)),
                               overrides)
        if wanted.gpus > 0:
            wanting[spec.kind] = wanting.get(spec.kind, 0) + 1
    if wanting:
        counts = ", ".join(f"{n} {kind}" for kind, n in sorted(wanting.items()))
        raise UsageError(
            f"<command line>: {counts} task(s) of this recipe ask for a GPU (train.device / "
            "eval.device: cuda) and the runner has no GPU slots; give a runner with GPUs "
            "(--runner runners/slurm.yaml on a cluster) or run on the CPU with "
            "train.device=cpu eval.device=cpu")


def run_trackers(trackers: Sequence[str] | None, runner: Runner | None = None) -> list[str]:
    """The experiment trackers of a run: ``trackers`` (``--tracker``) if given, else
    ``$COTRAINCTL_TRACKERS`` if set, else the runner profile's ``trackers``; every one known
    and its package installed, else :class:`~cotrainctl.errors.UsageError` (exit 2)."""
    import os

    from cotrainctl.errors import UsageError
    from cotrainctl.train.trackers import TrackerError, resolve_trackers

    profile = getattr(getattr(runner, "profile", None), "trackers", None)
    try:
        return resolve_trackers(trackers, os.environ, profile)
    except TrackerError as error:
        raise UsageError(f"<command line>: {error}") from None


def check_run_environment() -> None:
    """Refuse a ``$COTRAINCTL_MALLOC`` or ``$COTRAINCTL_TUNING`` that is none of its values
    (:class:`~cotrainctl.errors.UsageError`, exit 2): every training of the run reads them."""
    from cotrainctl.policy.tuning_mode import tuning_mode
    from cotrainctl.train.memory import malloc_mode

    malloc_mode()
    tuning_mode()


def run_sweep(recipe: str | Path | Recipe | LoadedRecipe, *,
              store: str | Path | Store | None = None,
              profile: str | Path | Runner | None = None,
              overrides: Sequence[str] = (),
              dry_run: bool = False,
              progress: SweepProgress | None = None,
              lease_s: float | None = None,
              trackers: Sequence[str] | None = None) -> SweepOutcome:
    """Plan ``recipe``, record it in ``store``, run its tasks on a runner; resume-safe.

    ``recipe``: a YAML file, a :class:`Recipe` model or a :class:`LoadedRecipe`; ``overrides``
    (``dotted.field=value``) apply to it. ``store``: a folder, a database URL or an open
    :class:`Store` (default ``./store``). ``profile``: a runner profile file (default
    ``runners/local.yaml`` if present, else a local runner), or a :class:`Runner` the caller
    owns (it is not closed here; ``lease_s`` then sets the lease, default 60 s).
    ``trackers``: experiment trackers of the trainings (``tensorboard``, ``mlflow``,
    ``wandb``; default ``$COTRAINCTL_TRACKERS``, else the profile's ``trackers``): they reach
    every task through the runner's task environment and change no task id
    (``docs/tracking.md``).

    Running the same recipe again skips finished tasks and resumes interrupted ones. With
    ``dry_run`` nothing is opened or written: the outcome carries the plan only. Bad input
    (recipe, overrides, profile, a bad ``$COTRAINCTL_MALLOC`` or ``$COTRAINCTL_TUNING``)
    raises before the store is opened or written.
    """
    from cotrainctl.runners.base import Runner
    from cotrainctl.runners.coordinator import Coordinator
    from cotrainctl.runners.profile import load_runner
    from cotrainctl.store.db import Store, resolve_store
    from cotrainctl.store.writes import record_plan
    from cotrainctl.train.trackers import SWEEP_ENV, TRACKERS_ENV

    check_run_environment()
    loaded, recipe_path = load(recipe, overrides)
    plan, warnings = plan_loaded(loaded, require_data=not dry_run)
    if dry_run:
        run_trackers(trackers)
        return SweepOutcome(plan.name, plan, dry_run=True, warnings=warnings)
    progress = progress or SweepProgress()
    # the runner profile is checked before the store is opened: bad input changes nothing
    owned = not isinstance(profile, Runner)
    if isinstance(profile, Runner):
        runner, lease = profile, 60.0 if lease_s is None else lease_s
    else:
        root = store.layout.root if isinstance(store, Store) else resolve_store(store)[1].root
        runner, lease = load_runner(profile, root)
        lease = lease if lease_s is None else lease_s
    try:
        chosen = run_trackers(trackers, runner)
        runner.set_task_env({**runner.task_env, TRACKERS_ENV: ",".join(chosen),
                             SWEEP_ENV: plan.name})
        _refuse_gpu_tasks_without_gpus(plan, runner)
        db, _ = _open_store(store)
        _, new = record_plan(db, plan, recipe_path=recipe_path, recipe_text=loaded.text,
                             overrides=list(overrides), retries=loaded.recipe.retries,
                             retry_backoff_s=loaded.recipe.retry_backoff_s)
        progress.started(SweepStart(plan.name, len(plan.cells), len(plan.tasks), new, db.url))
        overrides_by_kind = getattr(getattr(runner, "profile", None), "overrides", {}) or {}
        # plan order is cell by cell, inputs first: a cell's evaluation runs soon after its
        # training instead of after every training of the sweep
        coordinator = Coordinator(db, runner, list(plan.tasks), retries=loaded.recipe.retries,
                                  backoff_s=loaded.recipe.retry_backoff_s, lease_s=lease,
                                  overrides=overrides_by_kind,
                                  on_change=lambda c: progress.changed(c))
        try:
            outcome = coordinator.run()
            progress.changed(coordinator, final=True)
        finally:
            progress.finished()
    finally:
        if owned:
            runner.close()
    return SweepOutcome(plan.name, plan, new_tasks=new, counts=dict(outcome.counts),
                        interrupted=outcome.interrupted, store_error=outcome.store_error,
                        store_patience_s=coordinator.store_patience_s,
                        events=list(coordinator.events), store_url=db.url,
                        warnings=warnings, exit_code=outcome.exit_code)


#: demos per dataset drawn as behaviour curves (enough for a mean and its band)
DEMO_CURVES = 50


def demo_behaviour(db: Store, session: Any, sweep: str) -> dict[str, list[Any]]:
    """Behaviour curves of the demos the sweep trained on: ``D_T`` and ``D_S`` → curves.

    The largest target and sim datasets of the sweep's trainings, their first
    :data:`DEMO_CURVES` episodes, sampled like the rollouts (normalized slider error at 1 Hz).
    Datasets without slider poses (e.g. imported real data) are skipped.
    """
    from cotrainctl.errors import CotrainError
    from cotrainctl.evaluate.criteria import demo_behaviour_curve
    from cotrainctl.sim.scenario import load_scenario
    from cotrainctl.store.results import BEHAVIOUR_HZ, training_datasets
    from cotrainctl.tasks.base import InputArtifact
    from cotrainctl.tasks.dataset_view import open_dataset

    curves: dict[str, list[Any]] = {}
    for role, task_id in sorted(training_datasets(session, sweep).items()):
        path = db.layout.artifact_dir("dataset", task_id)
        try:
            dataset = open_dataset(InputArtifact(role, task_id, "dataset", {}, path))
        except (OSError, ValueError, CotrainError):
            continue
        if not {"slider_state", "target"} <= set(dataset.keys):
            continue
        try:
            frame_hz = load_scenario(str(dataset.attrs.get("scenario", role))).task.control_hz
        except (OSError, ValueError, CotrainError):
            continue
        dataset.load(["slider_state", "target"])
        label = "D_T" if role == "target" else "D_S"
        curves[label] = [
            demo_behaviour_curve(episode["slider_state"], episode["target"], frame_hz,
                                 BEHAVIOUR_HZ)
            for episode in (dataset.episode(i)
                            for i in range(min(DEMO_CURVES, dataset.n_episodes)))
        ]
    return curves


#: how to get pandas, named when :func:`results` finds it missing
PANDAS_HINT = "pip install 'cotrainctl[pandas]' (or pip install 'pandas>=2,<3')"


def _pandas() -> Any:
    try:
        import pandas
    except ImportError:
        raise ImportError(f"cotrainctl.api.results returns a pandas DataFrame and pandas is not "
                          f"installed: {PANDAS_HINT}; without pandas, `cotrainctl results SWEEP "
                          "-o FILE.csv` writes the same table") from None
    return pandas


def results(sweep: str, *, store: str | Path | Store | None = None) -> pandas.DataFrame:
    """``cotrainctl results SWEEP`` as a :class:`pandas.DataFrame`, read in this process.

    One row per evaluated policy × checkpoint × evaluation (sim or real), with the same
    columns, in the same order, as the command's CSV
    (:func:`cotrainctl.analysis.results.results_rows`): identity (sweep, policy_id, eval_id,
    eval, checkpoint, step, is_best), the cell (α, |D_T|, |D_S|, strategy, seed, …, the axes
    as ``axis.<name>``, every ``train.<name>`` / ``eval.<name>`` parameter) and the metrics
    (n_success, n_trials, success_rate, se = sqrt(p(1−p)/n), action_mse, test_loss and their
    window SEs). Absent values are NaN in numeric columns and None in the others; lists and
    dicts are JSON text, as in the CSV.

    Args:
        sweep: The sweep's name.
        store: A folder, a database URL or an open :class:`Store` (default ``./store``). The
            store is only read; one opened here is closed again.

    Raises:
        ImportError: pandas is not installed (``pip install 'cotrainctl[pandas]'``).
        NoStoreError: no store there; :class:`UsageError` for an unknown sweep.
    """
    pd = _pandas()
    from cotrainctl.analysis.results import results_columns, results_rows
    from cotrainctl.store.db import Store
    from cotrainctl.store.results import load_sweep_results

    db = store if isinstance(store, Store) else Store.open(store, create=False)
    try:
        with db.session(readonly=True) as session:
            loaded = load_sweep_results(session, sweep)
    finally:
        if db is not store:
            db.dispose()
    rows = results_rows(loaded)
    columns = results_columns(rows)
    return pd.DataFrame.from_records(rows, columns=columns)


__all__ = ["SweepOutcome", "SweepProgress", "SweepStart", "demo_behaviour", "load", "plan_loaded",
           "results", "run_sweep", "run_trackers"]

