"""The ``cotrainctl`` command line. Each verb lives in its own module with a ``register(app)``."""

from __future__ import annotations

import importlib
import os
import sys
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from cotrainctl.cli.common import (
    LOG_ENV,
    add_artifacts_option,
    configure_logging,
    handle_errors,
    log_level,
    reflow_command_help,
    restore_interrupt_signal,
)
from cotrainctl.cli.complete import add_value_completion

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


class LogLevel(str, Enum):
    debug = "debug"
    info = "info"
    warning = "warning"
    error = "error"


@app.callback()
def _root(version: Annotated[bool, typer.Option(
              "--version", callback=_print_version, is_eager=True,
              help="Print cotrainctl's version and exit.")] = False,
          level: Annotated[LogLevel | None, typer.Option(
              "--log-level", case_sensitive=False, show_default=False,
              help=f"Log what the coordinator, runners and store do, at this level and up, "
                   f"to stderr (default: ${LOG_ENV}, else warning).")] = None,
          verbose: Annotated[int, typer.Option(
              "--verbose", "-v", count=True, show_default=False,
              help="Log more: -v info, -vv debug (--log-level overrides it).")] = 0,
          log_file: Annotated[Path | None, typer.Option(
              "--log-file", metavar="PATH", show_default=False, dir_okay=False,
              help="Also append the log lines to this file.")] = None) -> None:
    """Declarative experiments for sim-and-real cotraining of diffusion policies."""
    configure_logging(log_level(level.value if level is not None else None, verbose),
                      log_file)


#: one module per verb (or group of verbs); order is the order of --help
COMMAND_MODULES: list[str] = [
    "run",
    "cost",
    "status",
    "results_cmd",
    "results_export",
    "sync_cmd",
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
    add_value_completion(app)  # Tab completes sweep names, task ids, recipe files and fields
    reflow_command_help(app)  # docstring paragraphs wrap to the terminal, not the source
    return app


def _pipe_closed(self: object) -> None:
    """What a rich console does when its reader went away: raise, for :func:`main`."""
    raise BrokenPipeError(32, "Broken pipe")


def main() -> None:
    """The ``cotrainctl`` program: run the app, exit with its code.

    A reader that stops early (``cotrainctl status | head -1``) ends the program quietly
    with exit code 0: stdout is pointed at /dev/null so that Python's final flush has nowhere
    to fail (https://docs.python.org/3/library/signal.html#note-on-sigpipe).
    """
    import rich.console

    restore_interrupt_signal()
    # --help goes through typer's own console; rich's default would exit 1 on a closed pipe
    rich.console.Console.on_broken_pipe = _pipe_closed  # type: ignore[method-assign]
    try:
        build_app()
        code = handle_errors(app)
        sys.stdout.flush()
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        code = 0
    sys.exit(code)


if __name__ == "__main__":
    main()
