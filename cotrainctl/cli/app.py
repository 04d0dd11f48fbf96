"""The ``cotrainctl`` command line. Each verb lives in its own module with a ``register(app)``."""

from __future__ import annotations

import importlib
import sys

import typer

from cotrainctl.cli.common import (
    add_artifacts_option,
    handle_errors,
    reflow_command_help,
    restore_interrupt_signal,
)

app = typer.Typer(
    name="cotrainctl",
    help="Declarative experiments for sim-and-real cotraining of diffusion policies.",
    no_args_is_help=True,
    add_completion=True,  # --install-completion, --show-completion (bash, zsh, fish)
    pretty_exceptions_enable=False,
)

def _print_version(value: bool) -> None:
    if value:
        import platform

        from cotrainctl import __version__

        typer.echo(f"cotrainctl {__version__} (Python {platform.python_version()})")
        raise typer.Exit(0)


@app.callback()
def _root(version: bool = typer.Option(
        False, "--version", callback=_print_version, is_eager=True,
        help="Print cotrainctl's version and exit.")) -> None:
    """Declarative experiments for sim-and-real cotraining of diffusion policies."""


#: one module per verb (or group of verbs); order is the order of --help
COMMAND_MODULES: list[str] = [
    "run",
    "cost",
    "status",
    "results_cmd",
    "results_export",
    "store_cmd",
    "sweep_cmd",
    "dashboard",
    "export",
    "datasets_cmd",
    "sim",
    "teleop",
]


def build_app() -> typer.Typer:
    for name in COMMAND_MODULES:
        importlib.import_module(f"cotrainctl.cli.{name}").register(app)
    add_artifacts_option(app)  # --artifacts DIR beside every --store
    reflow_command_help(app)  # docstring paragraphs wrap to the terminal, not the source
    return app


def main() -> None:
    restore_interrupt_signal()
    build_app()
    sys.exit(handle_errors(app))


if __name__ == "__main__":
    main()
