"""Running a sweep from the command line: progress bars over :func:`cotrainctl.api.run_sweep`."""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path
from typing import Any

from rich.live import Live
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from cotrainctl.api import SweepOutcome, SweepProgress, SweepStart, run_sweep
from cotrainctl.cli.common import err
from cotrainctl.recipe.loader import LoadedRecipe
from cotrainctl.runners.coordinator import Coordinator
from cotrainctl.store.models import TaskState

log = logging.getLogger(__name__)


class RunDisplay(SweepProgress):
    """Live view: tasks done / total, and one bar per running task fed by its progress file.

    On a terminal it redraws twice a second; elsewhere (CI, logs) it prints one line per
    transition instead.
    """

    def __init__(self, total: int = 0, *, live: bool | None = None) -> None:
        self.live_enabled = sys.stderr.isatty() if live is None else live
        self.progress = Progress(TextColumn("{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                                 TimeElapsedColumn(), console=err, transient=False)
        self.overall = self.progress.add_task("tasks", total=total, info="")
        self.bars: dict[str, Any] = {}
        self.printed = 0
        self.last_draw = 0.0
        self.live: Live | None = None

    def __enter__(self) -> RunDisplay:
        if self.live_enabled:
            self.live = Live(self.progress, console=err, refresh_per_second=4)
            self.live.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.live is not None:
            live, self.live = self.live, None
            live.__exit__(*exc)

    def started(self, start: SweepStart) -> None:
        """Print what runs and start drawing."""
        err.print(f"sweep [bold]{start.name}[/]: {start.cells} cells, {start.tasks} tasks "
                  f"({start.new_tasks} new) in {start.store_url}")
        log.info("planned sweep %s: %d cells, %d tasks (%d new) in %s", start.name,
                 start.cells, start.tasks, start.new_tasks, start.store_url)
        self.progress.update(self.overall, total=start.tasks)
        self.__enter__()

    def changed(self, coordinator: Coordinator, *, final: bool = False) -> None:
        self(coordinator, final=final)

    def finished(self) -> None:
        self.__exit__(None, None, None)

    def __call__(self, coordinator: Coordinator, *, final: bool = False) -> None:
        for line in coordinator.events[self.printed:]:
            err.print(f"  {line}", highlight=False, markup=False)
        self.printed = len(coordinator.events)
        now = time.time()
        if now - self.last_draw < 0.5 and not final:
            return
        self.last_draw = now
        counts = coordinator.counts()
        done = sum(counts.get(s, 0) for s in TaskState.DONE)
        self.progress.update(self.overall, completed=done,
                             info=f"{counts.get(TaskState.RUNNING, 0)} running, "
                                  f"{counts.get(TaskState.FAILED, 0)} failed")
        running = coordinator.running_progress()
        for task_id in list(self.bars):
            if task_id not in coordinator.active:
                self.progress.remove_task(self.bars.pop(task_id))
        for task_id in coordinator.active:
            task = coordinator.tasks[task_id]
            payload = running.get(task_id, {})
            info = " ".join(f"{k}={_fmt(v)}" for k, v in payload.get("info", {}).items())
            if task_id not in self.bars:
                self.bars[task_id] = self.progress.add_task(
                    f"  {task.kind} {task_id[:8]}", total=payload.get("total") or 1, info=info)
            self.progress.update(self.bars[task_id], completed=payload.get("done", 0),
                                 total=payload.get("total") or 1, info=info)


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def execute_plan(recipe: Path | LoadedRecipe, *, overrides: list[str],
                 runner_path: Path | None, store_location: str | None,
                 trackers: list[str] | None = None) -> int:
    """Run a sweep (:func:`run_sweep`) with the live display, print the outcome. Exit code."""
    outcome = run_sweep(recipe, store=store_location, profile=runner_path, overrides=overrides,
                        progress=RunDisplay(), trackers=trackers)
    print_outcome(outcome)
    return outcome.exit_code


def print_outcome(outcome: SweepOutcome) -> None:
    """One line: how the sweep ended, and what to do next."""
    summary = ", ".join(f"{n} {state}" for state, n in sorted(outcome.counts.items()))
    if outcome.store_error is not None:
        from cotrainctl.runners.faults import store_fault_advice

        err.print(f"error: the store stayed unwritable for {outcome.store_patience_s:g} s "
                  f"({outcome.store_error}); running work was stopped: {summary}.\n"
                  f"fix: {store_fault_advice(outcome.store_error)}; finished work is kept and "
                  "the rest resumes from its checkpoints.", markup=False, highlight=False)
    elif outcome.interrupted:
        err.print(f"[yellow]interrupted[/]: {summary}. Run the same command again to resume.")
    elif outcome.exit_code:
        err.print(f"[red]finished with failures[/]: {summary}. See: cotrainctl status "
                  f"{outcome.name} --state failed")
    else:
        err.print(f"[green]done[/]: {summary}. Next: cotrainctl report {outcome.name}")
    log.info("sweep %s ended with exit code %d: %s", outcome.name, outcome.exit_code, summary)
