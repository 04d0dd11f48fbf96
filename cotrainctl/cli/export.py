"""``cotrainctl export``: write a self-contained policy bundle for running on a robot."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cotrainctl.cli.common import err, out
from cotrainctl.cli.run import StoreOpt
from cotrainctl.errors import UsageError


def _policy_folder(policy: str, store: str | None) -> Path:
    """A checkpoint/training-output folder, or the artifacts of a policy task (a kind that
    produces policies: train, finetune, …)."""
    path = Path(policy)
    if path.exists():
        return path
    from cotrainctl.store.db import Store
    from cotrainctl.store.models import TaskState
    from cotrainctl.store.queries import find_task
    from cotrainctl.tasks.base import POLICY
    from cotrainctl.tasks.registry import kinds_producing

    db = Store.open(store, create=False)
    with db.session(readonly=True) as session:
        task = find_task(session, policy)
        kind, state, task_id = task.kind, task.state, task.id
    policy_kinds = kinds_producing(POLICY)
    if kind not in policy_kinds:
        raise UsageError(f"task {task_id[:12]} is a {kind} task; export a task of a kind that "
                         f"produces policies ({', '.join(sorted(policy_kinds))})")
    if state != TaskState.SUCCEEDED:
        raise UsageError(f"task {task_id[:12]} has not finished ({state}); nothing to export")
    return db.layout.artifact_dir(kind, task_id)


def export(
    policy: Annotated[str, typer.Argument(help="A train/finetune task id (or prefix), a "
                                               "training output folder or a checkpoint folder.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="The bundle folder to write.")],
    step: Annotated[str | None, typer.Option(help="Checkpoint step of a training output "
                                                  "(default: the latest).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing bundle.")] = False,
    allow_nonfinite: Annotated[bool, typer.Option(
        "--allow-nonfinite", help="Export weights that hold NaN or infinite values (with a "
                                  "warning) instead of refusing them.")] = False,
    store: StoreOpt = None,
) -> None:
    """Export a policy bundle: weights, config, normalizer, the traced policy and a loader.

    The bundle's loader.py needs only torch and numpy (no cotrainctl): load(device),
    predict(obs) and predict_chunk(obs). Tracing the policy (torch.export) takes a few seconds
    per DDIM step.

    Every checkpoint file is checked first: a missing, truncated or corrupt one is refused
    (exit code 2) naming the file, and so are weights holding NaN or infinite values unless
    --allow-nonfinite is given.
    """
    from cotrainctl.evaluate.export import export_bundle

    def warn(message: str) -> None:
        err.print(f"warning: {message}", markup=False, highlight=False)

    source = _policy_folder(policy, store)
    with err.status(f"exporting {source} (tracing the policy with torch.export)"):
        bundle = export_bundle(source, output, step=step, overwrite=force,
                               allow_nonfinite=allow_nonfinite, warn=warn)
    out.print(str(bundle), highlight=False)


def register(app: typer.Typer) -> None:
    """Add the ``export`` command to the app."""
    app.command("export")(export)
