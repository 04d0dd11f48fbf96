"""The ``cotrainctl`` command line. Each verb lives in its own module with a ``register(app)``.

The program starts quickly (``--help``, every Tab of shell completion): the root lists its
commands from :data:`COMMANDS` and imports a command's module only when that command is used
(:class:`LazyGroup`); nothing here imports more than typer.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Iterator, Mapping, MutableMapping
from contextlib import contextmanager
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer
import typer.main
from typer.core import TyperCommand, TyperGroup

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

#: a click command (typer >= 0.26 carries its own copy of click, older typer uses click's)
Command = Any

#: every command and group: name → (the module of ``cotrainctl.cli`` whose ``register(app)``
#: adds it, the one line ``--help`` lists for it). Commands come first, groups last, as typer
#: lists them; the order is the order of ``--help``. The root help and the completion of
#: command names are made from this table alone: a command's module is imported only when the
#: command is run, asked for its own help or completed (:class:`LazyGroup`). Each line is the
#: first paragraph of the command's docstring (a group's ``help``), joined into one line;
#: tests/cli/test_startup.py checks them against the commands.
COMMANDS: dict[str, tuple[str, str]] = {
    "validate": ("run", "Check recipes: YAML, schema, sweep axes, the scenarios they name, the "
                        "task graph."),
    "run": ("run", "Plan a recipe, record it in the store, run its tasks; resume-safe."),
    "schema": ("run", "Write the recipe JSON Schema (for editor autocompletion) and the recipe "
                      "reference."),
    "cost": ("cost", "Forecast what a recipe still costs: CPU- and GPU-hours per kind and the "
                     "wall time."),
    "tune": ("tune_cmd", "Measure the fastest kernels of the policies of recipes (or of the "
                         "presets) once on this machine, and write them to the tuning cache "
                         "that trainings read."),
    "status": ("status", "Counts by state and kind per sweep, running tasks with age and "
                         "heartbeat, failed tasks with the last lines of their log. With --watch: "
                         "a live view of the same, with each running task's progress, until "
                         "every task is finished or blocked by a failed input."),
    "logs": ("status", "Print a task's log; with --follow, tail it until the task is finished."),
    "retry": ("status", "Make failed (or cancelled, interrupted) tasks runnable again; then "
                        "`cotrainctl run`."),
    "verify": ("status", "Check every succeeded task's outputs against their checksums."),
    "cancel": ("status", "Cancel a sweep's unfinished tasks (a running coordinator stops their "
                         "work, Slurm jobs are cancelled). Tasks shared with other sweeps are "
                         "cancelled too."),
    "report": ("results_cmd", "Best-α tables, α curves, plateaus, power laws, … from the store "
                              "alone (never changes it)."),
    "record": ("results_cmd", "Record operator-judged real-world trials of a policy; reports "
                              "show them marked real."),
    "import": ("results_cmd", "Validate an external dataset (e.g. real robot demos) and "
                              "register it in the store."),
    "results": ("results_export", "A study as one table: a row per policy × checkpoint × "
                                  "evaluation with every parameter of its cell (α, |D_T|, |D_S|, "
                                  "strategy, seed, preset, steps, …) and its metrics (successes, "
                                  "trials, rate, SE, action MSE, test loss)."),
    "sync": ("sync_cmd", "Write a sweep that already ran into an experiment tracker, one run "
                         "per policy."),
    "tag": ("sweep_cmd", "Label a sweep with short tags and a note; status and reports show "
                         "them."),
    "dashboard": ("dashboard", "Serve live pages over the store: sweeps, cell grids, training "
                               "curves, videos, reports."),
    "export": ("export", "Export a policy bundle: weights, config, normalizer, the traced "
                         "policy and a loader."),
    "export-dataset": ("datasets_cmd", "Write a stored dataset in LeRobot v3 layout (parquet "
                                       "frames, MP4 camera streams)."),
    "teleop": ("teleop", "Drive the pusher with the keyboard; successful episodes are appended "
                         "to OUTPUT."),
    "store": ("store_cmd", "Store maintenance: migrations, locations, disk space."),
    "sweep": ("sweep_cmd", "Archive, delete and restore sweeps."),
    "sim": ("sim", "Planar-pushing scenarios: presets, shifts, previews."),
}

#: the modules of :data:`COMMANDS`, each once, in their order
COMMAND_MODULES: list[str] = list(dict.fromkeys(module for module, _ in COMMANDS.values()))


def load_commands(module: str) -> dict[str, Command]:
    """The click commands and groups that ``cotrainctl.cli.<module>`` registers, by name, made
    as :func:`typer.main.get_command` makes the root's: with ``--artifacts`` beside every
    ``--store``, value completion and reflowed help."""
    sub = typer.Typer(pretty_exceptions_short=app.pretty_exceptions_short,
                      rich_markup_mode=app.rich_markup_mode)
    importlib.import_module(f"cotrainctl.cli.{module}").register(sub)
    add_artifacts_option(sub)  # --artifacts DIR beside every --store
    add_value_completion(sub)  # Tab completes sweep names, task ids, recipe files and fields
    reflow_command_help(sub)  # docstring paragraphs wrap to the terminal, not the source
    return dict(typer.main.get_group(sub).commands)


class _Commands(MutableMapping[str, Command]):
    """A group's commands: every name of :data:`COMMANDS` is there from the start, and its
    module is imported (:func:`load_commands`) the first time one of its commands is read."""

    def __init__(self, given: Mapping[str, Command]) -> None:
        self._names = list(dict.fromkeys([*COMMANDS, *given]))
        self._made: dict[str, Command] = dict(given)

    def made(self, name: str) -> bool:
        return name in self._made

    def __getitem__(self, name: str) -> Command:
        if name not in self._made and name in self._names and name in COMMANDS:
            for made, command in load_commands(COMMANDS[name][0]).items():
                self._made.setdefault(made, command)
        if name not in self._names:
            raise KeyError(name)
        return self._made[name]

    def __contains__(self, name: object) -> bool:
        return name in self._names

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._names))

    def __len__(self) -> int:
        return len(self._names)

    def __setitem__(self, name: str, command: Command) -> None:
        if name not in self._names:
            self._names.append(name)
        self._made[name] = command

    def __delitem__(self, name: str) -> None:
        self._names.remove(name)
        self._made.pop(name, None)


class LazyGroup(TyperGroup):
    """The root group: its commands are made on demand (:class:`_Commands`).

    Listing them (the root ``--help``, completing a command name) shows :data:`COMMANDS`'
    lines without importing any command module; running a command, its ``--help`` or the
    completion of its parameters imports only that command's module.
    """

    def __init__(self, **attrs: Any) -> None:
        super().__init__(**attrs)
        self.commands = _Commands(self.commands)
        self._listing = 0

    @contextmanager
    def _summaries(self) -> Iterator[None]:
        self._listing += 1
        try:
            yield
        finally:
            self._listing -= 1

    def list_commands(self, ctx: Any) -> list[str]:
        return list(self.commands)

    def get_command(self, ctx: Any, cmd_name: str) -> Command | None:
        commands = self.commands
        if self._listing and isinstance(commands, _Commands) and cmd_name in COMMANDS \
                and not commands.made(cmd_name):
            return TyperCommand(name=cmd_name, help=COMMANDS[cmd_name][1],
                                rich_markup_mode=self.rich_markup_mode)
        return commands.get(cmd_name)

    def format_help(self, ctx: Any, formatter: Any) -> None:
        with self._summaries():
            super().format_help(ctx, formatter)

    def shell_complete(self, ctx: Any, incomplete: str) -> list[Any]:
        with self._summaries():
            return super().shell_complete(ctx, incomplete)


app = typer.Typer(
    name="cotrainctl",
    help="Declarative experiments for sim-and-real cotraining of diffusion policies.",
    no_args_is_help=True,
    add_completion=True,  # --install-completion, --show-completion (bash, zsh, fish)
    pretty_exceptions_enable=False,
    cls=LazyGroup,  # commands are imported when used, not to list them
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
          quiet: Annotated[bool, typer.Option(
              "--quiet", "-q", show_default=False,
              help="Log less: errors only (--log-level overrides it).")] = False,
          log_file: Annotated[Path | None, typer.Option(
              "--log-file", metavar="PATH", show_default=False, dir_okay=False,
              help="Also append the log lines to this file.")] = None) -> None:
    """Declarative experiments for sim-and-real cotraining of diffusion policies."""
    configure_logging(log_level(level.value if level is not None else None, verbose, quiet),
                      log_file)


def build_app() -> typer.Typer:
    """The app, ready to run (its commands are made when they are used)."""
    return app


#: set by the shell hook of ``--install-completion`` when a Tab asks for completions
COMPLETE_ENV = "_COTRAINCTL_COMPLETE"


def _pipe_closed(self: object) -> None:
    """What a rich console does when its reader went away: raise, for :func:`main`."""
    raise BrokenPipeError(32, "Broken pipe")


def main() -> None:
    """The ``cotrainctl`` program: run the app, exit with its code.

    A reader that stops early (``cotrainctl status | head -1``) ends the program quietly
    with exit code 0: stdout is pointed at /dev/null so that Python's final flush has nowhere
    to fail (https://docs.python.org/3/library/signal.html#note-on-sigpipe).
    """
    restore_interrupt_signal()
    if COMPLETE_ENV not in os.environ:  # a Tab's completions print without rich
        import rich.console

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
