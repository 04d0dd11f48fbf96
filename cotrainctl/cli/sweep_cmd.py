"""``cotrainctl tag`` and ``cotrainctl sweep archive|delete|restore``: labelling and retiring sweeps."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from cotrainctl.cli.common import err, out
from cotrainctl.cli.run import EmptyStoreOkOpt, StoreOpt
from cotrainctl.errors import UsageError

sweep_app = typer.Typer(help="Archive, delete and restore sweeps.", no_args_is_help=True)


def labels_line(tags: list[str], note: str) -> str | None:
    """``tags: a, b · note: …`` as safe console markup (None when the sweep has neither)."""
    parts = []
    if tags:
        parts.append(f"tags: {escape(', '.join(tags))}")
    if note:
        parts.append(f"note: {escape(note)}")
    return " · ".join(parts) if parts else None


def tag(sweep: Annotated[str, typer.Argument(help="Sweep name.")],
        add: Annotated[list[str] | None, typer.Option(
            "--add", help="Tag to add (repeat; letters, digits, _ . : -, at most 40).")] = None,
        remove: Annotated[list[str] | None, typer.Option(
            "--remove", help="Tag to remove (repeat).")] = None,
        note: Annotated[str | None, typer.Option(
            "--note", help="Free-text note (replaces the old one; '' clears it).")] = None,
        store: StoreOpt = None) -> None:
    """Label a sweep with short tags and a note; status and reports show them."""
    from cotrainctl.store.db import Store
    from cotrainctl.store.writes import update_sweep_labels

    db = Store.open(store, create=False)
    with db.session() as session:
        updated = update_sweep_labels(session, sweep, add=add or [], remove=remove or [],
                                      note=note)
        tags, text = list(updated.tags or []), updated.note or ""
    out.print(f"{escape(sweep)}: tags {escape(', '.join(tags)) if tags else '(none)'}",
              highlight=False)
    if text:
        out.print(f"note: {escape(text)}", highlight=False)


@sweep_app.command()
def delete(name: Annotated[str, typer.Argument(help="Sweep name.")],
           yes: Annotated[bool, typer.Option("--yes", help="Delete (default: dry run).")]
           = False,
           empty_ok: EmptyStoreOkOpt = False,
           store: StoreOpt = None) -> None:
    """Delete a sweep: its rows, published outputs, work folders, logs and report.

    A task another sweep uses (and every input of a task that stays) is kept. A dry run by
    default; --yes deletes. Refused while a coordinator runs any of the sweep's tasks.
    """
    from rich.progress import Progress

    from cotrainctl.store.db import Store
    from cotrainctl.store.guards import refuse_empty_database_with_files
    from cotrainctl.store.lifecycle import apply_sweep_delete, human_bytes, plan_sweep_delete

    db = Store.open(store, create=False)
    refuse_empty_database_with_files(db, "sweep delete", allowed=empty_ok)
    if yes:
        db.require_writable("sweep delete --yes")
    with db.session(readonly=True) as session:
        plan = plan_sweep_delete(session, db.layout, name)
    kinds: dict[str, int] = {}
    for kind in plan.remove.values():
        kinds[kind] = kinds.get(kind, 0) + 1
    out.print(f"sweep {escape(name)}: {'removes' if yes else 'would remove'} "
              f"{len(plan.remove)} tasks ("
              + (", ".join(f"{n} {k}" for k, n in sorted(kinds.items())) or "none")
              + f"), keeps {len(plan.kept_shared)} that other sweeps use; "
              + ("frees " if yes else "would free ")
              + ", ".join(f"{c} {human_bytes(b)}" for c, b in plan.bytes.items())
              + f" = {human_bytes(plan.total_bytes)}", highlight=False)
    if not yes:
        out.print("dry run: run again with --yes to delete", highlight=False)
        return
    with Progress(console=err, transient=True) as bar:
        job = bar.add_task("deleting", total=max(1, len(plan.remove)))
        freed = apply_sweep_delete(db, plan, lambda done, total: bar.update(job, completed=done))
    out.print(f"deleted sweep {escape(name)}: {len(plan.remove)} tasks, "
              f"{human_bytes(freed)} freed", highlight=False)


@sweep_app.command()
def archive(name: Annotated[str, typer.Argument(help="Sweep name.")],
            output: Annotated[Path, typer.Option("-o", "--output", help="The tarball to write.")],
            yes: Annotated[bool, typer.Option("--yes", help="Write it (default: dry run).")]
            = False,
            force: Annotated[bool, typer.Option("--force", help="Replace an existing file.")]
            = False,
            empty_ok: EmptyStoreOkOpt = False,
            store: StoreOpt = None) -> None:
    """Write a sweep's rows (JSON) and published outputs to a tarball for sweep restore.

    A dry run by default (what it would hold); --yes writes. The store is not changed: delete
    the sweep afterwards with cotrainctl sweep delete.
    """
    from rich.progress import Progress

    from cotrainctl.store.archive import archive_contents, write_archive
    from cotrainctl.store.db import Store
    from cotrainctl.store.lifecycle import human_bytes

    if output.exists() and not force:
        raise UsageError(f"<command line>: -o {output}: already exists; give a new file or "
                         "--force")
    if not output.parent.is_dir():
        raise UsageError(f"<command line>: -o {output}: no folder {output.parent}")
    from cotrainctl.store.guards import refuse_empty_database_with_files

    db = Store.open(store, create=False)
    refuse_empty_database_with_files(db, "sweep archive", allowed=empty_ok)
    rows, members = archive_contents(db, name)
    size = sum(path.stat().st_size for _, path in members)
    if not yes:
        out.print(f"sweep {escape(name)}: {len(rows['tasks'])} tasks, {len(members)} files "
                  f"({human_bytes(size)}) → {output}; dry run: run again with --yes to write",
                  highlight=False)
        return
    with Progress(console=err, transient=True) as bar:
        job = bar.add_task("archiving", total=max(1, len(members)))
        summary = write_archive(db, name, output,
                                lambda done, total: bar.update(job, completed=done))
    out.print(f"archived sweep {escape(name)}: {summary.tasks} tasks ({summary.published} "
              f"published), {summary.files} files, {human_bytes(summary.bytes)} → {output}",
              highlight=False)


@sweep_app.command()
def restore(archive_file: Annotated[Path, typer.Argument(
                help="A tarball written by cotrainctl sweep archive.")],
            empty_ok: EmptyStoreOkOpt = False,
            store: StoreOpt = None) -> None:
    """Load an archived sweep into this store (tasks it already has are kept as they are)."""
    from cotrainctl.recipe.checks import sweep_name_problem
    from cotrainctl.store.archive import ArchiveRules, read_archive_rows, restore_archive
    from cotrainctl.store.db import Store
    from cotrainctl.tasks.registry import known_kinds

    rules = ArchiveRules(frozenset(known_kinds()), sweep_name_problem)
    read_archive_rows(archive_file, rules)  # a bad file fails before the store is opened
    from cotrainctl.store.guards import refuse_empty_database_with_files

    db = Store.open(store, create=False)
    refuse_empty_database_with_files(db, "sweep restore", allowed=empty_ok)
    db.require_writable("sweep restore")
    summary = restore_archive(db, archive_file, rules)
    out.print(f"restored sweep {escape(summary.name)}: {summary.new_tasks} new tasks "
              f"({summary.files} files), {summary.existing_tasks} the store already had",
              highlight=False)


def register(app: typer.Typer) -> None:
    app.command()(tag)
    app.add_typer(sweep_app, name="sweep")
