"""``cotrainctl status``, ``logs``, ``retry``, ``cancel``: what ran, what runs, what failed."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer
from rich.console import RenderableType
from rich.panel import Panel
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from cotrainctl.cli.common import EXIT_CORRUPT, EXIT_INTERRUPTED, err, out, print_json
from cotrainctl.cli.run import StoreOpt
from cotrainctl.errors import UsageError

#: ``cotrainctl.store.models.TaskState.ALL``, the task states in their order, without importing
#: SQLAlchemy for ``--help`` (tests/cli/test_startup.py checks that the two agree); the
#: functions below import ``TaskState`` where they run
TASK_STATES = ("pending", "ready", "running", "succeeded", "failed", "interrupted", "cancelled")
STATE_STYLE = {"succeeded": "green", "failed": "red", "running": "cyan", "interrupted": "yellow",
               "cancelled": "magenta", "ready": "blue", "pending": "dim"}


def _age(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    seconds = max(0.0, seconds)
    if seconds < 90:
        return f"{seconds:.0f}s"
    if seconds < 5400:
        return f"{seconds / 60:.0f}m"
    return f"{seconds / 3600:.1f}h"


def render_status(status, now: float) -> None:  # type: ignore[no-untyped-def]
    for part in status_parts(status, now):
        out.print(part)


def status_parts(status, now: float, bars: bool = False) -> list[RenderableType]:  # type: ignore[no-untyped-def]
    """What ``status`` shows of one sweep: counts per kind and state, running tasks (with a
    progress bar each when ``bars``), failed tasks with the end of their log."""
    parts: list[RenderableType] = []
    totals = status.totals()
    table = Table("kind", *[f"[{STATE_STYLE[s]}]{s}[/]" for s in TASK_STATES], "total",
                  title=Text(f"sweep {status.name}"), title_justify="left")
    for kind in sorted(status.counts):
        states = status.counts[kind]
        table.add_row(kind, *[str(states.get(s, "")) for s in TASK_STATES],
                      str(sum(states.values())))
    table.add_row("[bold]all[/]", *[f"[bold]{totals.get(s, '')}[/]" for s in TASK_STATES],
                  f"[bold]{sum(totals.values())}[/]")
    parts.append(table)
    if status.running:
        running = Table("task", "what", "attempt", "age", "heartbeat", "progress", "job",
                        title="running", title_justify="left")
        if bars:
            running.add_column("")
        for task in status.running:
            progress = task.progress or {}
            done, total = progress.get("done"), progress.get("total")
            info = " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                            for k, v in (progress.get("info") or {}).items())
            bar = f"{done}/{total} {info}".strip() if total else "-"
            job = f"{task.external_id} {task.external_state or ''}".strip() \
                if task.runner != "local" else f"pid {task.external_id}"
            running.add_row(task.id[:12], Text(task.label or task.kind), str(task.attempt),
                            _age(now - task.started_at),
                            _age(now - task.heartbeat_at) + " ago" if task.heartbeat_at else "-",
                            Text(bar), Text(job),
                            *([_progress_bar(done, total)] if bars else []))
        parts.append(running)
    for task in status.failed:
        title = failed_title(task)
        parts.append(Panel(Text(task.error[-2000:] or "(no log)"), title=title,
                           title_align="left", border_style="red"))
    return parts


def failed_title(task) -> Text:  # type: ignore[no-untyped-def]
    """A failed task's panel title; a permanent failure (not retried) says so."""
    from cotrainctl.errors import PERMANENT_MARK, is_permanent

    # logs and labels are user text: never parsed as markup
    mark = [(f" ({PERMANENT_MARK})", "bold red")] if is_permanent(task.error) else []
    return Text.assemble(("failed", "red"), *mark, f" {task.kind} {task.id[:12]} after "
                         f"{task.attempts} attempts: {task.label}")


def superseded_line(db) -> str | None:  # type: ignore[no-untyped-def]
    """The count of superseded tasks (in no sweep's current plan, never succeeded: the
    failures of a plan a corrected recipe replaced), which no sweep above counts."""
    from cotrainctl.store.gc import superseded_tasks
    from cotrainctl.store.models import TaskState

    with db.session(readonly=True) as session:
        found = superseded_tasks(session)
    if not found:
        return None
    failed = sum(1 for _, state in found.values() if state == TaskState.FAILED)
    return (f"{len(found)} superseded task(s) in this store ({failed} failed) belong to no "
            "sweep's current plan (a recipe run again after a fix replaced them) and are not "
            "counted above; `cotrainctl store gc --yes` removes them")


def _progress_bar(done: object, total: object) -> RenderableType:
    if not isinstance(done, (int, float)) or not isinstance(total, (int, float)) or total <= 0:
        return ""
    return ProgressBar(total=float(total), completed=min(float(done), float(total)), width=24)


# -- status --watch ---------------------------------------------------------------------------
@dataclass
class SweepEnd:
    """Whether a sweep's work is over: every task finished, or pending behind a failed or
    cancelled input (nothing can run it until a retry)."""

    name: str
    unfinished: int
    blocked: int

    @property
    def over(self) -> bool:
        return self.unfinished == 0


def sweep_end(session, sweep) -> SweepEnd:  # type: ignore[no-untyped-def]
    """Count a sweep's tasks that may still run (not finished, not blocked by a failed input)."""
    from cotrainctl.store.models import TaskState
    from cotrainctl.store.queries import sweep_graph

    states, inputs = sweep_graph(session, sweep.id)
    dead = (TaskState.FAILED, TaskState.CANCELLED)
    blocked: set[str] = set()
    changed = True
    while changed:  # blocked spreads downstream of failed and cancelled tasks
        changed = False
        for task_id, state in states.items():
            if task_id in blocked or state in TaskState.DONE:
                continue
            if any(states.get(i) in dead or i in blocked for i in inputs.get(task_id, [])):
                blocked.add(task_id)
                changed = True
    unfinished = sum(1 for t, s in states.items() if s not in TaskState.DONE and t not in blocked)
    return SweepEnd(sweep.name, unfinished, len(blocked))


def _watch_footer(ends: list[SweepEnd], interval: float, over: bool) -> Text:
    if over:
        blocked = sum(e.blocked for e in ends)
        return Text("sweep finished" + (f"; {blocked} task(s) blocked by failed or cancelled "
                                        "inputs" if blocked else ""), style="bold green")
    left = sum(e.unfinished for e in ends)
    return Text(f"{left} task(s) to go; refreshing every {interval:g}s (Ctrl-C to stop "
                "watching)", style="dim")


def watch_status(db, sweep: str | None, interval: float) -> None:  # type: ignore[no-untyped-def]
    """Refresh the status view until every watched sweep's work is over (Ctrl-C stops)."""
    from rich.console import Group
    from rich.live import Live

    from cotrainctl.store.queries import all_sweeps, find_sweep, sweep_status

    def snapshot() -> tuple[list, list[SweepEnd]]:
        with db.session(readonly=True) as session:
            sweeps = [find_sweep(session, sweep)] if sweep else all_sweeps(session)
            return ([sweep_status(session, s) for s in sweeps],
                    [sweep_end(session, s) for s in sweeps])

    statuses, ends = snapshot()
    if not statuses:
        out.print("no sweeps in the store yet; start one with: cotrainctl run RECIPE")
        return
    try:
        with Live(console=out, auto_refresh=False, transient=False) as live:
            while True:
                now = time.time()
                over = all(e.over for e in ends)
                parts = [part for s in statuses for part in status_parts(s, now, bars=True)]
                live.update(Group(*parts, _watch_footer(ends, interval, over)), refresh=True)
                if over:
                    return
                time.sleep(interval)
                statuses, ends = snapshot()
    except KeyboardInterrupt:
        err.print("stopped watching (the sweep's tasks go on)")
        raise typer.Exit(EXIT_INTERRUPTED) from None


# -- logs --follow ----------------------------------------------------------------------------
def _emit(data: bytes) -> None:
    typer.echo(data.decode("utf-8", errors="replace"), nl=False)


def follow_log(db, task_id: str, attempt: int | None, tail: int | None,  # type: ignore[no-untyped-def]
               interval: float = 0.5) -> None:
    """Print a task's log as it grows until the task is finished (``tail -f``); a retry's new
    attempt is followed too unless ``attempt`` fixes one."""
    try:
        _follow(db, task_id, attempt, tail, interval)
    except KeyboardInterrupt:
        err.print("stopped following the log (the task goes on)")
        raise typer.Exit(EXIT_INTERRUPTED) from None


def _follow(db, task_id: str, attempt: int | None, tail: int | None,  # type: ignore[no-untyped-def]
            interval: float) -> None:
    from cotrainctl.store.models import TaskState
    from cotrainctl.store.queries import latest_attempt, task_state

    number, offset, path, waiting = None, 0, None, False
    while True:
        with db.session(readonly=True) as session:
            state = task_state(session, task_id)
            row = latest_attempt(session, task_id, attempt)
        if state is None:
            raise UsageError(f"task {task_id[:12]} is no longer in the store (its sweep was "
                             "deleted)")
        finished = state in TaskState.DONE
        if row is None and finished:
            raise UsageError(f"task {task_id[:12]} has no attempt"
                             + (f" {attempt}" if attempt else "") + " and is " + state)
        if row is None and not waiting:
            err.print(f"waiting for the first attempt of task {task_id[:12]} …")
            waiting = True
        if row is not None and row.number != number:
            if number is not None:
                _drain(path, offset)
                # attempts that began and ended between two looks are printed whole
                for skipped in _attempt_logs(db, task_id, number + 1, row.number - 1):
                    typer.echo(f"── attempt {skipped[0]} ──")
                    _drain(skipped[1], 0)
                typer.echo(f"── attempt {row.number} ──")
            number, path, offset = row.number, Path(row.log_path), 0
            if tail and path.exists():
                data = path.read_bytes()
                lines = data.splitlines(keepends=True)
                _emit(b"".join(lines[-tail:]))
                offset = len(data)
        if path is not None:
            offset = _drain(path, offset, whole_lines=not finished)
        if finished:
            return
        time.sleep(interval)


def _attempt_logs(db, task_id: str, first: int, last: int) -> list[tuple[int, Path]]:  # type: ignore[no-untyped-def]
    """(number, log path) of the task's attempts ``first`` to ``last``."""
    from cotrainctl.store.queries import attempt_logs

    with db.session(readonly=True) as session:
        rows = attempt_logs(session, task_id, first, last)
    return [(number, Path(log)) for number, log in rows]


def _drain(path: Path | None, offset: int, whole_lines: bool = False) -> int:
    """Print what the file holds past ``offset`` (up to its last newline with ``whole_lines``);
    returns the new offset."""
    if path is None or not path.exists():
        return offset
    with path.open("rb") as handle:
        handle.seek(offset)
        data = handle.read()
    if whole_lines:
        end = data.rfind(b"\n")
        data = data[: end + 1] if end >= 0 else b""
    if data:
        _emit(data)
    return offset + len(data)


# -- the commands ------------------------------------------------------------------------------
def status(sweep: Annotated[str | None, typer.Argument(help="Sweep name (default: all).")]
           = None,
           state: Annotated[str | None, typer.Option(
               "--state", help=f"Only list tasks in this state ({', '.join(TASK_STATES)}).")]
           = None,
           json_out: Annotated[bool, typer.Option("--json", help=(
               "Print one JSON list instead, an object per sweep: name, counts "
               "{kind: {state: n}}, totals {state: n}, running [{id, kind, label, attempt, "
               "started_at, heartbeat_at, progress, external_id, external_state, runner}], "
               "failed [{id, kind, label, attempts, error}], updated_at, tags, note "
               "(times: Unix seconds)."))]
           = False,
           watch: Annotated[bool, typer.Option(
               "--watch", help="Refresh until the sweep's tasks are all finished "
                               "(Ctrl-C stops watching).")] = False,
           interval: Annotated[float, typer.Option(
               "--interval", help="Seconds between refreshes with --watch.")] = 2.0,
           store: StoreOpt = None) -> None:
    """Counts by state and kind per sweep, running tasks with age and heartbeat, failed tasks
    with the last lines of their log. With --watch: a live view of the same, with each
    running task's progress, until every task is finished or blocked by a failed input."""
    from cotrainctl.store.db import Store
    from cotrainctl.store.queries import all_sweeps, find_sweep, sweep_status

    if state is not None and state not in TASK_STATES:
        raise UsageError(f"--state must be one of {', '.join(TASK_STATES)}, got '{state}'")
    if watch and (json_out or state is not None):
        raise UsageError("<command line>: --watch shows the whole live view; it does not "
                         "combine with --json or --state")
    if not interval > 0:
        raise UsageError(f"<command line>: --interval must be a number of seconds > 0, "
                         f"got {interval:g}")
    db = Store.open(store, create=False)
    if watch:
        watch_status(db, sweep, interval)
        return
    now = time.time()
    with db.session(readonly=True) as session:
        sweeps = [find_sweep(session, sweep)] if sweep else all_sweeps(session)
        statuses = [sweep_status(session, s, state=state) for s in sweeps]
    if json_out:
        print_json([s.to_json() for s in statuses])
        return
    if not statuses:
        out.print("no sweeps in the store yet; start one with: cotrainctl run RECIPE")
    from cotrainctl.cli.sweep_cmd import labels_line  # tags and note (cotrainctl tag)
    for s in statuses:
        if (labels := labels_line(s.tags, s.note)) is not None:
            out.print(f"sweep {s.name} · {labels}", highlight=False)
        render_status(s, now)
    if statuses and state is None and (line := superseded_line(db)) is not None:
        out.print(line, style="dim", markup=False, highlight=False)

def logs(task: Annotated[str, typer.Argument(help="Task id (or a unique prefix).")],
         attempt: Annotated[int | None, typer.Option(help="Attempt number (default: last).")]
         = None,
         tail: Annotated[int | None, typer.Option(help="Only the last N lines.")] = None,
         follow: Annotated[bool, typer.Option(
             "--follow", "-f", help="Keep printing as the log grows until the task is "
                                    "finished (Ctrl-C stops).")] = False,
         store: StoreOpt = None) -> None:
    """Print a task's log; with --follow, tail it until the task is finished."""
    from cotrainctl.store.db import Store
    from cotrainctl.store.queries import find_task, latest_attempt

    if tail is not None and tail < 1:
        raise UsageError(f"<command line>: --tail must be a number of lines >= 1, got {tail}")
    db = Store.open(store, create=False)
    if follow:
        with db.session(readonly=True) as session:
            found = find_task(session, task)
        follow_log(db, found.id, attempt, tail)
        return
    with db.session(readonly=True) as session:
        found = find_task(session, task)
        row = latest_attempt(session, found.id, attempt)
    if row is None:
        raise UsageError(f"task {found.id[:12]} ({found.kind}) has no attempt"
                         + (f" {attempt}" if attempt else " yet"))
    path = Path(row.log_path)
    if not path.exists():
        raise UsageError(f"log file {path} of task {found.id[:12]} is gone")
    lines = path.read_text(errors="replace").splitlines()
    typer.echo("\n".join(lines[-tail:] if tail else lines))

def retry(task: Annotated[str | None, typer.Argument(help="Task id (or prefix).")] = None,
          failed: Annotated[bool, typer.Option("--failed", help="Every failed task.")]
          = False,
          sweep: Annotated[str | None, typer.Option(help="Limit --failed to a sweep.")]
          = None,
          force: Annotated[bool, typer.Option(
              "--force", help="Re-make TASK whatever its state (e.g. a corrupt succeeded "
                              "task), with every task downstream of it.")] = False,
          store: StoreOpt = None) -> None:
    """Make failed (or cancelled, interrupted) tasks runnable again; then `cotrainctl run`.

    With --force, TASK and all its dependents are reset and their outputs discarded, so
    they are made again (refused while one of them runs).
    """
    from cotrainctl.store.db import Store
    from cotrainctl.store.models import TaskState
    from cotrainctl.store.queries import failed_task_ids, find_sweep, find_task
    from cotrainctl.store.writes import force_retry, reset_for_retry

    if (task is None) == (not failed):
        raise UsageError("give a TASK id or --failed (one of them)")
    if force and task is None:
        raise UsageError("--force re-makes one TASK (and its dependents); give its id")
    db = Store.open(store, create=False)
    with db.session() as session:
        if task is not None:
            found = find_task(session, task)
            if force:
                reset = force_retry(session, db.layout, found.id)
                out.print(f"{found.kind} {found.id[:12]} and {len(reset) - 1} dependent "
                          "task(s) will be made again; run the recipe again (or cotrainctl "
                          "run --resume SWEEP)")
                return
            if found.state == TaskState.SUCCEEDED:
                raise UsageError(f"task {found.id[:12]} ({found.kind}) succeeded; to make "
                                 f"it again give --force: cotrainctl retry --force "
                                 f"{found.id[:12]}")
            ids = [found.id]
        else:
            ids = failed_task_ids(session, find_sweep(session, sweep).id if sweep else None)
        n = reset_for_retry(session, ids)
    out.print(f"{n} task(s) ready to retry; run the recipe again (or cotrainctl run "
              "--resume SWEEP) to execute them")

def verify(sweep: Annotated[str | None, typer.Argument(
               help="Sweep name (default: the whole store).")] = None,
           store: StoreOpt = None,
           as_json: Annotated[bool, typer.Option("--json", help=(
               "Print one JSON object instead: sweep (null: the whole store), checked "
               "(succeeded tasks verified), corrupt [{id, kind, label, problems [text], "
               "retry (the command that re-makes it)}]. The exit code is the same."))]
           = False) -> None:
    """Check every succeeded task's outputs against their checksums.

    The database itself gets SQLite's full integrity check first, whatever its size.
    Exit codes: 0 all intact, 3 some task's outputs are corrupt (each listed, with the
    command that re-makes it), 2 unknown sweep or no store, 4 a damaged database.
    """
    from cotrainctl.store.db import Store
    from cotrainctl.store.integrity import verify_tasks
    from cotrainctl.store.queries import find_sweep, sweep_task_ids

    db = Store.open(store, create=False)
    db.check_integrity(quick=False)
    with db.session(readonly=True) as session:
        ids = sweep_task_ids(session, find_sweep(session, sweep).id) if sweep else None
        checked, corrupt = verify_tasks(session, db.layout, ids)
    where = f"sweep {sweep}" if sweep else "the store"
    if as_json:
        print_json({"sweep": sweep, "checked": checked, "corrupt": [
            {"id": task.id, "kind": task.kind, "label": task.label,
             "problems": list(task.problems),
             "retry": f"cotrainctl retry --force {task.id[:12]}"} for task in corrupt]})
        if corrupt:
            raise typer.Exit(EXIT_CORRUPT)
        return
    if not corrupt:
        out.print(f"{checked} succeeded task(s) of {where} verified: all intact",
                  markup=False, highlight=False)
        return
    for task in corrupt:
        out.print(f"corrupt {task.kind} {task.id[:12]} {task.label}", markup=False,
                  highlight=False)
        for problem in task.problems[:10]:
            out.print(f"  {problem}", markup=False, highlight=False)
        if len(task.problems) > 10:
            out.print(f"  … {len(task.problems) - 10} more", markup=False, highlight=False)
        out.print(f"  re-make it: cotrainctl retry --force {task.id[:12]}", markup=False,
                  highlight=False)
    out.print(f"{len(corrupt)} of {checked} succeeded task(s) of {where} are corrupt",
              markup=False, highlight=False)
    raise typer.Exit(EXIT_CORRUPT)

def cancel(sweep: Annotated[str, typer.Argument(help="Sweep name.")],
           store: StoreOpt = None) -> None:
    """Cancel a sweep's unfinished tasks (a running coordinator stops their work, Slurm jobs
    are cancelled). Tasks shared with other sweeps are cancelled too."""
    from cotrainctl.store.db import Store
    from cotrainctl.store.queries import find_sweep, running_jobs, sweep_task_ids
    from cotrainctl.store.writes import cancel_tasks

    db = Store.open(store, create=False)
    with db.session() as session:
        ids = sweep_task_ids(session, find_sweep(session, sweep).id)
        jobs = [(r, job) for r, job in running_jobs(session, ids) if r == "slurm"]
        n = cancel_tasks(session, ids)
    cancelled_jobs = _cancel_jobs(jobs)
    out.print(f"cancelled {n} task(s) of sweep {sweep}"
              + (f" and {cancelled_jobs} Slurm job(s)" if cancelled_jobs else ""))


def _cancel_jobs(jobs: list[tuple[str, str]]) -> int:
    if not jobs:
        return 0
    from cotrainctl.runners.slurm import scancel_jobs

    return scancel_jobs([job for _, job in jobs])


def register(app: typer.Typer) -> None:
    app.command()(status)
    app.command()(logs)
    app.command()(retry)
    app.command()(verify)
    app.command()(cancel)
