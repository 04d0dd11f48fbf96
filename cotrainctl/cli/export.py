"""``cotrainctl export``: write a self-contained policy bundle for running on a robot."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cotrainctl.cli.common import out


def export(
    policy: Annotated[Path, typer.Argument(help="A checkpoint folder or a train/finetune output "
                                                "folder (checkpoints/<step>/).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="The bundle folder to write.")],
    step: Annotated[str | None, typer.Option(help="Checkpoint step of a training output "
                                                  "(default: the latest).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing bundle.")] = False,
) -> None:
    """Export a policy bundle: weights, config, normalizer and a loader with predict(obs)."""
    from cotrainctl.evaluate.export import export_bundle

    bundle = export_bundle(policy, output, step=step, overwrite=force)
    out.print(str(bundle), highlight=False)


def register(app: typer.Typer) -> None:
    """Add the ``export`` command to the app."""
    app.command("export")(export)
