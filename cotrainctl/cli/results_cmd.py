"""``cotrainctl report``, ``record`` and ``import``: reading results, adding real-world ones."""

from __future__ import annotations

import hashlib
import time
import webbrowser
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

from cotrainctl.cli.common import err, out
from cotrainctl.cli.run import StoreOpt
from cotrainctl.errors import UsageError

FORMATS = ("md", "html", "csv")
#: the keys of ``report --json`` (documented in the command's help)
REPORT_JSON_HELP = (
    "Print one JSON object instead of the tables: sweep (or compare, the two names), folder, "
    "tables (the headline tables, each with title, columns, rows of the printed cells and "
    "notes), files {markdown, html, csv, figures, videos} (the paths written) and missing.")


def _formats(text: str) -> tuple[str, ...]:
    chosen = tuple(f.strip() for f in text.split(",") if f.strip())
    bad = [f for f in chosen if f not in FORMATS]
    if bad or not chosen:
        raise UsageError(f"--format takes a comma-separated subset of {', '.join(FORMATS)}, "
                         f"got '{text}'")
    return chosen


def report(sweep: Annotated[str | None, typer.Argument(help="Sweep name.")] = None,
           output: Annotated[Path | None, typer.Option(
               "-o", "--output", help="Folder (default: <store>/reports/<sweep>).")] = None,
           formats: Annotated[str, typer.Option(
               "--format", help="Comma-separated: md, html, csv.")] = "md,html,csv",
           compare: Annotated[tuple[str, str] | None, typer.Option(
               "--compare", help="Two sweeps side by side: --compare A B.")] = None,
           open_it: Annotated[bool, typer.Option("--open", help="Open the HTML report.")]
           = False,
           store: StoreOpt = None,
           as_json: Annotated[bool, typer.Option("--json", help=REPORT_JSON_HELP)] = False,
           ) -> None:
    """Best-α tables, α curves, plateaus, power laws, … from the store alone (never changes it).

    Writes Markdown, a self-contained HTML page, PNG figures and CSVs of every table, and prints
    the headline tables. A section the sweep lacks data for says what is missing.
    """
    from cotrainctl.api import demo_behaviour
    from cotrainctl.recipe.loader import report_block
    from cotrainctl.report.build import build_report, headline_tables
    from cotrainctl.report.build import compare as compare_reports
    from cotrainctl.store.db import Store
    from cotrainctl.store.results import load_sweep_results

    chosen = _formats(formats)
    if (sweep is None) == (compare is None):
        raise UsageError("give a SWEEP or --compare SWEEP_A SWEEP_B (one of them)")
    db = Store.open(store, create=False)
    if output is None:  # the report goes into the store's own folder
        db.require_writable("report (without -o DIR)")
    with db.session(readonly=True) as session:
        names = [sweep] if sweep is not None else list(compare or ())
        loaded = [load_sweep_results(session, name) for name in names]
        for results in loaded:
            results.recipe.update(report_block(results.recipe))
        if sweep is not None:
            loaded[0].dataset_behaviour = demo_behaviour(db, session, sweep)
    tables = []
    if compare is not None:
        folder = output or db.layout.reports / f"{compare[0]}-vs-{compare[1]}"
        files = compare_reports(loaded[0], loaded[1], folder, chosen)
    else:
        folder = output or db.layout.reports / str(sweep)
        tables = headline_tables(loaded[0])
        if not as_json:
            for table in tables:
                out.print(table)
        files = build_report(loaded[0], folder, chosen)
    if as_json:
        from cotrainctl.cli.common import print_json

        print_json({
            "sweep": sweep, "compare": list(compare) if compare is not None else None,
            "folder": str(folder), "tables": [_table_json(table) for table in tables],
            "files": {"markdown": _path(files.markdown), "html": _path(files.html),
                      "csv": [str(p) for p in files.csv],
                      "figures": [str(p) for p in files.figures],
                      "videos": [str(p) for p in files.videos]},
            "missing": list(loaded[0].missing)})
    for note in loaded[0].missing:
        err.print(f"[yellow]missing[/]: {escape(note)}")
    written = [p for p in (files.markdown, files.html) if p is not None]
    err.print(f"report written to {folder}/ ("
              + ", ".join(p.name for p in written) + f", {len(files.csv)} CSV, "
              f"{len(files.figures)} figures)")
    if open_it and files.html is not None:
        webbrowser.open(files.html.resolve().as_uri())


def _path(path: Path | None) -> str | None:
    return None if path is None else str(path)


def _table_json(table: Any) -> dict[str, Any]:
    """A printed (rich) table as plain values: title, columns, rows of its cells, notes."""
    columns = [str(column.header) for column in table.columns]
    cells = [[str(cell) for cell in column._cells] for column in table.columns]
    rows = [list(row) for row in zip(*cells, strict=True)] if cells else []
    return {"title": None if table.title is None else str(table.title), "columns": columns,
            "rows": rows, "notes": None if table.caption is None else str(table.caption)}


def record(policy: Annotated[str, typer.Argument(help="Train/finetune task id (or prefix).")],
           trials: Annotated[Path | None, typer.Option(
               "--trials", help="CSV of outcomes: trial, success[, note].")] = None,
           prompt: Annotated[bool, typer.Option(
               "--prompt", help="Type outcomes one line per trial instead.")] = False,
           set_name: Annotated[str, typer.Option(
               "--set", help="Initial conditions the trials used: a named set (real20, "
                             "invented here) or your own CSV file with columns x,y,theta.")
           ] = "real20",
           store: StoreOpt = None) -> None:
    """Record operator-judged real-world trials of a policy; reports show them marked real."""
    from cotrainctl.evaluate.real import prompt_results, read_results_csv, summarize, trial_records
    from cotrainctl.plan.spec import task_id as make_task_id
    from cotrainctl.store.db import Store
    from cotrainctl.store.queries import find_task
    from cotrainctl.store.results import REAL_EVAL_KIND
    from cotrainctl.store.writes import record_real_trials
    from cotrainctl.tasks.base import POLICY
    from cotrainctl.tasks.registry import kinds_producing

    if (trials is None) == (not prompt):
        raise UsageError("give --trials results.csv or --prompt (one of them)")
    db = Store.open(store, create=False)
    with db.session(readonly=True) as session:
        target = find_task(session, policy)
        policy_kinds = kinds_producing(POLICY)
        if target.kind not in policy_kinds:
            raise UsageError(f"task {target.id[:12]} is a {target.kind} task; record real "
                             f"trials for a policy, a task of a kind that produces policies "
                             f"({', '.join(sorted(policy_kinds))})")
        policy_id = target.id
    if trials is not None:
        results = read_results_csv(trials, set_name=set_name)
        source = hashlib.sha256(trials.read_bytes()).hexdigest()
    else:
        results = prompt_results(input, print, set_name=set_name)
        source = f"prompt-{time.time()}"
    rows = trial_records(results, set_name=set_name)
    params = {"set": rows[0]["initial_condition_set"] if rows else set_name, "source": source}
    real_id = make_task_id(REAL_EVAL_KIND, 1, params, {"policy": policy_id})
    summary = summarize(results)
    with db.session() as session:
        record_real_trials(session, real_id=real_id, kind=REAL_EVAL_KIND, policy_id=policy_id,
                           params=params, label=f"real-world trials ({set_name})",
                           summary=summary,
                           trials=[{**row, "checkpoint": "real"} for row in rows])
    out.print(f"recorded {summary['n_trials']} real trials for policy {policy_id[:12]}: "
              f"{summary['successes']} successes ({summary['success_rate']:.0%} ± "
              f"{summary['se']:.0%}) as {real_id[:12]}")


def import_dataset(path: Annotated[Path, typer.Argument(
                       help="A zarr dataset (episode layout) or a LeRobot v3 dataset folder.")],
                   copy: Annotated[bool, typer.Option(
                       "--copy", help="Copy into the store instead of referencing it.")] = False,
                   maps: Annotated[list[str] | None, typer.Option(
                       "--map", help="LeRobot: FIELD=FEATURE, e.g. state=observation.state[0:3] "
                       "(repeat; fields: state, action, slider_state, target, overhead_camera, "
                       "wrist_camera).")] = None,
                   mapping_file: Annotated[Path | None, typer.Option(
                       "--mapping", help="LeRobot: a YAML file of FIELD: FEATURE lines.")] = None,
                   image_size: Annotated[str | None, typer.Option(
                       "--image-size", help="H,W: resize and centre-crop camera images "
                       "(a converted copy).")] = None,
                   store: StoreOpt = None) -> None:
    """Validate an external dataset (e.g. real robot demos) and register it in the store.

    A zarr store is referenced read-only (or copied with --copy), never modified; recipes use
    it with ``datasets.target.path: PATH``. A LeRobot v3 dataset (``meta/info.json``) is
    converted into the store (``--map``/``--mapping`` name its features); so is a zarr store
    with ``--image-size``. The same source and settings are the same import task.
    """
    from cotrainctl.store.db import Store
    from cotrainctl.tasks.registry import kind_version

    params, summary = _import_params(path, copy, maps or [], mapping_file, image_size)
    db = Store.open(store)  # like run, an import may start a store (it adds, never removes)
    spec_id, summary = _run_import(db, path, params, summary, kind_version("import"))
    converted = params.get("format") == "lerobot" or "image_size" in params
    use = (str(db.layout.artifact_dir("import", spec_id).resolve() / "episodes.zarr")
           if converted else params["path"])
    shape = summary.get("image_shape")
    out.print(f"imported {path}: {summary['episodes']} episodes, {summary['frames']} frames, "
              f"images {tuple(shape) if shape else None} as task {spec_id[:12]}; use it in a "
              f"recipe with datasets.target.path: {use}")


def _import_params(path: Path, copy: bool, maps: list[str], mapping_file: Path | None,
                   image_size: str | None) -> tuple[dict[str, Any], dict[str, Any]]:
    """Check the source and the options (nothing touched yet); the import task's params."""
    from cotrainctl.data import lerobot
    from cotrainctl.data.episodes import validate_store
    from cotrainctl.errors import DatasetError

    size = lerobot.parse_image_size(image_size) if image_size is not None else None
    source = path.expanduser().resolve()
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset")
    params: dict[str, Any] = {"path": str(source), "mode": "copy" if copy else "reference"}
    if lerobot.is_lerobot_dataset(path):
        lerobot.require_extra()
        info = lerobot.read_info(path)
        given, where = lerobot.parse_mapping_options(maps)
        if mapping_file is not None:
            from_file, file_where = lerobot.load_mapping_file(mapping_file)
            given, where = {**from_file, **given}, {**file_where, **where}
        resolved = lerobot.resolve_mapping(info, given, where)
        reader = lerobot.LeRobotReader(info, resolved, size)  # reads the frame tables: checks them
        reader.check_streams()
        params.update(mode="copy", format="lerobot", mapping=lerobot.mapping_text(resolved))
        summary = {"episodes": reader.n_episodes, "frames": info.total_frames}
    else:
        if path.is_dir() and not ((path / "zarr.json").exists() or (path / ".zgroup").exists()):
            raise DatasetError(f"{path}: neither a zarr episode store (zarr.json) nor a LeRobot "
                               "v3 dataset (meta/info.json)")
        if maps or mapping_file is not None:
            raise UsageError("<command line>: --map/--mapping name LeRobot features; "
                             f"{path} is a zarr episode store")
        summary = validate_store(path)
        if copy:
            from cotrainctl.data.fingerprint import outside_links

            links = outside_links(path)
            if links:
                raise DatasetError(f"{path}: symbolic links point outside the dataset ("
                                   + ", ".join(links[:5]) + "); --copy would follow them out. "
                                   "Remove them, or import without --copy")
        if size is not None and summary["image_shape"] is None:
            raise UsageError(f"<command line>: --image-size {image_size}: {path} holds no camera "
                             "images (a state-only dataset)")
    if size is not None:  # a converted copy (a plain zarr import keeps a recipe's params)
        params.update(mode="copy", format=params.get("format", "zarr"), image_size=list(size))
    return params, summary


def _run_import(db: Any, path: Path, params: dict[str, Any], summary: dict[str, Any],
                version: int) -> tuple[str, dict[str, Any]]:
    """Record the import task and run it here; (task id, its summary)."""
    from cotrainctl.plan.builder import Plan
    from cotrainctl.plan.spec import TaskSpec
    from cotrainctl.runners.coordinator import Coordinator
    from cotrainctl.runners.local import LocalProfile, LocalRunner
    from cotrainctl.store.queries import task_summary
    from cotrainctl.store.writes import record_plan

    spec = TaskSpec("import", version, params, {}, f"import {path}")
    record_plan(db, Plan(f"import-{spec.short_id}", [], {spec.id: spec}))
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0))
    try:
        outcome = Coordinator(db, runner, [spec.id], retries=0).run()
    finally:
        runner.close()
    if outcome.exit_code:
        raise UsageError(f"import of {path} failed; see cotrainctl logs {spec.short_id}")
    with db.session(readonly=True) as session:
        recorded = task_summary(session, spec.id)
    return spec.id, {**summary, **recorded}


def register(app: typer.Typer) -> None:
    app.command()(report)
    app.command()(record)
    app.command("import")(import_dataset)
