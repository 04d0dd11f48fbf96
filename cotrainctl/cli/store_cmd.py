"""``cotrainctl store``: schema migrations, where things live, disk space (du, gc)."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.markup import escape

from cotrainctl.cli.common import err, out, print_json
from cotrainctl.cli.run import EmptyStoreOkOpt, StoreOpt
from cotrainctl.errors import UsageError

store_app = typer.Typer(help="Store maintenance: migrations, locations, disk space.",
                        no_args_is_help=True)


@store_app.command()
def upgrade(store: StoreOpt = None) -> None:
    """Apply pending schema migrations (Alembic) to the store."""
    from cotrainctl.store.db import Store

    db = Store.open(store, check=False, create=False)
    before = db.current_revision()
    db.upgrade()
    out.print(f"{db.url}: schema {before or '(empty)'} → {db.current_revision()}")


@store_app.command()
def init(store: StoreOpt = None) -> None:
    """Make a new, empty store (cotrainctl run also makes one); an existing one is kept."""
    from cotrainctl.errors import NoStoreError
    from cotrainctl.store.db import Store

    try:
        Store.open(store, create=False).dispose()
        existed = True
    except NoStoreError:
        existed = False
    db = Store.open(store)
    state = "already a store" if existed else "made a new store"
    out.print(f"{db.layout.root}: {state} (database {db.url}, schema {db.current_revision()})",
              highlight=False)


@store_app.command()
def info(store: StoreOpt = None,
         as_json: Annotated[bool, typer.Option("--json", help=(
             "Print one JSON object instead: database (URL, password hidden), schema "
             "(revision), read_only (why it cannot be written, or null), artifacts, work, logs, "
             "reports (absolute folders)."))] = False) -> None:
    """Where the store keeps its database, artifacts, work folders, logs and reports."""
    from cotrainctl.store.db import Store, display_url

    db = Store.open(store, create=False)
    layout = db.layout
    if as_json:
        print_json({"database": display_url(db.url), "schema": db.current_revision(),
                    "read_only": db.read_only,
                    **{name: str(getattr(layout, name).resolve())
                       for name in ("artifacts", "work", "logs", "reports")}})
        return
    out.print(f"database   {db.url} (schema {db.current_revision()})")
    for name in ("artifacts", "work", "logs", "reports"):
        out.print(f"{name:<10} {getattr(layout, name)}")


@store_app.command()
def du(sweep: Annotated[str | None, typer.Argument(help="Only this sweep.")] = None,
       as_json: Annotated[bool, typer.Option("--json", help=(
           "Print one JSON object instead (sizes in bytes): totals {artifacts, work, logs, "
           "reports, leftovers, database}, by_kind {kind: {tasks, artifacts, work, logs}}, "
           "sweeps [{name, tasks, artifacts, work, logs, reports, shared, total}]."))] = False,
       store: StoreOpt = None) -> None:
    """Disk space by kind and by sweep: published artifacts, work folders, logs, reports."""
    from rich.table import Table

    from cotrainctl.store.db import Store
    from cotrainctl.store.lifecycle import human_bytes
    from cotrainctl.store.usage import disk_usage

    db = Store.open(store, create=False)
    with db.session(readonly=True) as session:
        usage = disk_usage(session, db, sweep)
    if as_json:
        print_json(usage.to_json())
        return
    kinds = Table(title="by kind" + (f" (sweep {escape(sweep)})" if sweep else ""))
    for column in ("kind", "tasks", "artifacts", "work", "logs"):
        kinds.add_column(column, justify="left" if column == "kind" else "right")
    for kind, row in usage.by_kind.items():
        kinds.add_row(escape(kind), str(row["tasks"]), human_bytes(row["artifacts"]),
                      human_bytes(row["work"]), human_bytes(row["logs"]))
    out.print(kinds)
    sweeps = Table(title="by sweep (a task several sweeps use counts in each: see shared)")
    for column in ("sweep", "tasks", "artifacts", "work", "logs", "reports", "total", "shared"):
        sweeps.add_column(column, justify="left" if column == "sweep" else "right")
    for one in usage.sweeps:
        sweeps.add_row(escape(one.name), str(one.tasks), human_bytes(one.artifacts),
                       human_bytes(one.work), human_bytes(one.logs), human_bytes(one.reports),
                       human_bytes(one.total), human_bytes(one.shared))
    out.print(sweeps)
    out.print("store: " + ", ".join(f"{name} {human_bytes(size)}"
                                    for name, size in usage.totals.items()), highlight=False)


@store_app.command()
def gc(keep: Annotated[str | None, typer.Option(
           "--keep", help="'chosen': also remove checkpoints no evaluation chose.")] = None,
       yes: Annotated[bool, typer.Option("--yes", help="Remove (default: dry run).")] = False,
       empty_ok: EmptyStoreOkOpt = False,
       store: StoreOpt = None,
       as_json: Annotated[bool, typer.Option("--json", help=(
           "Print one JSON object instead: dry_run, bytes (what the plan frees), reasons "
           "[{reason, count, bytes}], prunes [{task, kind, checkpoints, kept}], notes [text]; "
           "with --yes also freed (bytes), removed, skipped [text]."))] = False) -> None:
    """Reclaim space: work folders of published tasks, leftovers, unchosen checkpoints.

    A dry run by default: prints what would go and how many bytes it frees; --yes removes it.
    Running or leased tasks are never touched, and every result (reports, verify) stays.
    """
    from rich.progress import Progress

    from cotrainctl.store.db import Store
    from cotrainctl.store.gc import KeepChosen, apply_gc, plan_gc
    from cotrainctl.store.lifecycle import human_bytes
    from cotrainctl.tasks.base import EVALUATION, POLICY
    from cotrainctl.tasks.registry import kinds_producing

    if keep not in (None, "chosen"):
        raise UsageError(f"<command line>: --keep '{keep}' is not allowed; the only value is "
                         "'chosen' (keep only the checkpoints an evaluation chose)")
    from cotrainctl.store.guards import refuse_empty_database_with_files

    db = Store.open(store, create=False)
    refuse_empty_database_with_files(db, "store gc", allowed=empty_ok)
    if yes:
        db.require_writable("store gc --yes")
    with db.session(readonly=True) as session:
        plan = plan_gc(session, db.layout, keep_chosen=KeepChosen(
            kinds_producing(POLICY), kinds_producing(EVALUATION)) if keep == "chosen" else None)
    if as_json:
        _gc_json(db, plan, yes)
        return
    for reason, (count, size) in plan.by_reason().items():
        out.print(f"{count:>6} {reason}: {human_bytes(size)}", highlight=False)
    for prune in plan.prunes:
        out.print(f"       {prune.kind} {prune.task_id[:12]}: remove checkpoints "
                  f"{', '.join(prune.checkpoints)}, keep {', '.join(prune.kept)}",
                  highlight=False)
    for note in plan.notes:
        err.print(f"[dim]{escape(note)}[/]")
    if not yes:
        out.print(f"dry run: would free {human_bytes(plan.bytes)} ({plan.bytes} bytes); "
                  "run again with --yes to remove", highlight=False)
        return
    with Progress(console=err, transient=True) as bar:
        job = bar.add_task("removing", total=len(plan.items) + len(plan.prunes))
        result = apply_gc(db, plan, lambda done, total: bar.update(job, completed=done))
    for skipped in result.skipped:
        err.print(f"[yellow]skipped[/] {escape(skipped)}")
    out.print(f"freed {human_bytes(result.freed)} ({result.freed} bytes) in {result.removed} "
              "removals", highlight=False)


def _gc_json(db, plan, yes: bool) -> None:  # type: ignore[no-untyped-def]
    """``store gc --json``: the plan (and with ``yes`` what was removed) as one document."""
    from cotrainctl.store.gc import apply_gc

    document: dict[str, object] = {
        "dry_run": not yes, "bytes": plan.bytes,
        "reasons": [{"reason": reason, "count": count, "bytes": size}
                    for reason, (count, size) in plan.by_reason().items()],
        "prunes": [{"task": prune.task_id, "kind": prune.kind,
                    "checkpoints": list(prune.checkpoints), "kept": list(prune.kept)}
                   for prune in plan.prunes],
        "notes": list(plan.notes)}
    if yes:
        result = apply_gc(db, plan)
        document.update(freed=result.freed, removed=result.removed,
                        skipped=list(result.skipped))
    print_json(document)


def register(app: typer.Typer) -> None:
    app.add_typer(store_app, name="store")
