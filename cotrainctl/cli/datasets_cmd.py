"""``cotrainctl export-dataset``: any stored dataset as a LeRobot v3 folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from cotrainctl.cli.common import err, out
from cotrainctl.cli.run import StoreOpt
from cotrainctl.errors import UsageError

DEFAULT_FPS = 10.0


def _open_source(source: str, store: str | None) -> tuple[Any, str]:
    """(EpisodeDataset, description) of a zarr store path or a dataset task id."""
    from cotrainctl.data.episodes import EpisodeDataset

    path = Path(source)
    if path.exists():
        return EpisodeDataset.open(path), str(path)
    from cotrainctl.store.db import Store
    from cotrainctl.store.models import TaskState
    from cotrainctl.store.queries import find_task
    from cotrainctl.tasks.base import DATASET, InputArtifact
    from cotrainctl.tasks.dataset_view import open_dataset
    from cotrainctl.tasks.registry import kinds_producing

    db = Store.open(store, create=False)
    with db.session(readonly=True) as session:
        task = find_task(session, source)
        kind, state, task_id, params = task.kind, task.state, task.id, dict(task.params)
    dataset_kinds = kinds_producing(DATASET)
    if kind not in dataset_kinds:
        raise UsageError(f"task {task_id[:12]} is a {kind} task; export-dataset takes a task "
                         f"of a kind that produces datasets ({', '.join(sorted(dataset_kinds))})"
                         " or a zarr store path")
    if state != TaskState.SUCCEEDED:
        raise UsageError(f"task {task_id[:12]} has not finished ({state}); nothing to export")
    artifact = InputArtifact("dataset", task_id, kind, params, db.layout.artifact_dir(kind,
                                                                                       task_id))
    return open_dataset(artifact, validate=True), f"{kind} task {task_id[:12]}"


def _dataset_fps(dataset: Any) -> float | None:
    """The frame rate a dataset was recorded at: its ``fps`` attribute or its scenario's."""
    fps = dataset.attrs.get("fps")
    if isinstance(fps, (int, float)) and fps > 0:
        return float(fps)
    scenario = dataset.attrs.get("scenario")
    if not scenario:
        return None
    from cotrainctl.errors import CotrainError
    from cotrainctl.sim.scenario import load_scenario

    try:
        return float(load_scenario(str(scenario)).task.control_hz)
    except (OSError, ValueError, CotrainError):
        return None


def export_dataset(
    source: Annotated[str, typer.Argument(help="A dataset/datagen/import task id (or prefix) "
                                               "or a zarr episode store folder.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="The LeRobot folder to write "
                                                                "(new or empty).")],
    fps: Annotated[float | None, typer.Option(
        "--fps", help="Frame rate (default: the dataset's, from its scenario's control rate).")]
    = None,
    task: Annotated[str | None, typer.Option(
        "--task", help="The task string LeRobot stores with every episode.")] = None,
    store: StoreOpt = None,
) -> None:
    """Write a stored dataset in LeRobot v3 layout (parquet frames, MP4 camera streams)."""
    from rich.progress import Progress

    from cotrainctl.data import lerobot

    lerobot.require_extra()
    if fps is not None and fps <= 0:
        raise UsageError(f"<command line>: --fps must be > 0, got {fps}")
    if output.exists() and (not output.is_dir() or any(output.iterdir())):
        raise UsageError(f"<command line>: -o {output}: already exists and is not empty; give a "
                         "new folder")
    dataset, described = _open_source(source, store)
    rate = fps or _dataset_fps(dataset)
    if rate is None:
        err.print(f"[yellow]note[/]: {described} does not say its frame rate; writing "
                  f"{DEFAULT_FPS:g} fps (set --fps)")
        rate = DEFAULT_FPS
    with Progress(console=err, transient=True) as bar:
        job = bar.add_task("exporting episodes", total=dataset.n_episodes)
        summary = lerobot.export_lerobot(
            dataset, output, fps=rate, task=task or lerobot.DEFAULT_TASK,
            progress=lambda done, total: bar.update(job, completed=done))
    out.print(f"exported {described}: {summary['episodes']} episodes, {summary['frames']} "
              f"frames at {rate:g} fps, cameras: {', '.join(summary['cameras']) or 'none'} → "
              f"{output}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("export-dataset")(export_dataset)
