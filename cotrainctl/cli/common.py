"""What every command shares: consoles, JSON output, logging, error handling, exit codes."""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
from typing import TYPE_CHECKING, Any

from cotrainctl.errors import EXIT_STORE_UNAVAILABLE, CotrainError

if TYPE_CHECKING:  # at run time from __getattr__, below
    from cotrainctl.cli.console import CliConsole as CliConsole
    from cotrainctl.cli.console import err as err
    from cotrainctl.cli.console import out as out


#: the consoles (data goes to stdout ``out``, diagnostics to stderr ``err``) and their class
#: live in :mod:`cotrainctl.cli.console`, imported on first use (:func:`__getattr__`) so that
#: importing the app, ``--help`` of the root and shell completion do without rich's console
_CONSOLE_NAMES = ("CliConsole", "out", "err")


def __getattr__(name: str) -> Any:
    """``out``, ``err`` and ``CliConsole``, from :mod:`cotrainctl.cli.console` (made once)."""
    if name in _CONSOLE_NAMES:
        from cotrainctl.cli import console

        for each in _CONSOLE_NAMES:
            globals()[each] = getattr(console, each)
        return getattr(console, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def print_json(data: Any) -> None:
    """Print one JSON document on stdout (indented, with colours only on a terminal).

    What ``--json`` prints: plain numbers, strings, lists and objects, never console markup.
    """
    from cotrainctl.cli.console import out

    text = json.dumps(_finite(data), indent=2, ensure_ascii=False, allow_nan=False)
    if out.is_terminal:
        out.print_json(text)
    else:
        out.file.write(text + "\n")
        out.file.flush()


def _finite(data: Any) -> Any:
    """``data`` with NaN and infinite floats as null (JSON has no such numbers)."""
    if isinstance(data, float):
        return data if data == data and data not in (float("inf"), float("-inf")) else None
    if isinstance(data, dict):
        return {str(key): _finite(value) for key, value in data.items()}
    if isinstance(data, (list, tuple)):
        return [_finite(value) for value in data]
    return data


# -- logging ----------------------------------------------------------------------------------
LOG_LEVELS = ("debug", "info", "warning", "error")
#: the level when neither --log-level, -v nor $COTRAINCTL_LOG_LEVEL says one
DEFAULT_LOG_LEVEL = "warning"
LOG_ENV = "COTRAINCTL_LOG_LEVEL"
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


class _StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """Writes to whatever ``sys.stderr`` is at the time of each record (not at creation)."""

    def __init__(self) -> None:
        super().__init__()

    @property  # type: ignore[override]
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, value: Any) -> None:
        pass


def log_level(level: str | None, verbose: int = 0, quiet: bool = False) -> str:
    """The level to log at: ``level`` (--log-level), else one step down per ``-v`` from the
    default (error with ``-q``), else ``$COTRAINCTL_LOG_LEVEL``, else warning."""
    if level is None and quiet:
        if verbose:
            from cotrainctl.errors import UsageError

            raise UsageError("<command line>: -q/--quiet and -v/--verbose: give one of them")
        return "error"
    if level is None and verbose:
        return LOG_LEVELS[max(0, LOG_LEVELS.index(DEFAULT_LOG_LEVEL) - verbose)]
    chosen = (level or os.environ.get(LOG_ENV) or DEFAULT_LOG_LEVEL).strip().lower()
    if chosen not in LOG_LEVELS:
        from cotrainctl.errors import UsageError

        where = "--log-level" if level else f"${LOG_ENV}"
        raise UsageError(f"<command line>: {where} must be one of {', '.join(LOG_LEVELS)}, "
                         f"got '{chosen}'")
    return chosen


def configure_logging(level: str, log_file: str | os.PathLike[str] | None = None) -> None:
    """Send the ``cotrainctl`` loggers' records at ``level`` and above to stderr (and to
    ``log_file``, appended), one line each: time, level, logger, message.

    Calling it again replaces the handlers it installed before. Records still propagate, so
    a program that configured the root logger itself sees them too.
    """
    logger = logging.getLogger("cotrainctl")
    for handler in [h for h in logger.handlers if getattr(h, "_cotrainctl_cli", False)]:
        logger.removeHandler(handler)
        handler.close()
    handlers: list[logging.Handler] = [_StderrHandler()]
    if log_file is not None:
        handlers.append(logging.FileHandler(log_file, encoding="utf-8"))
    for handler in handlers:
        handler.setFormatter(logging.Formatter(LOG_FORMAT))
        handler._cotrainctl_cli = True  # type: ignore[attr-defined]
        logger.addHandler(handler)
    # the default leaves the level to the root logger's (warning unless a program set it)
    logger.setLevel(logging.NOTSET if level == DEFAULT_LOG_LEVEL else level.upper())

EXIT_OK, EXIT_TASK_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
#: ``cotrainctl verify``: some published output does not match its checksums
EXIT_CORRUPT = 3


def restore_interrupt_signal() -> None:
    """Make Ctrl-C / SIGINT interrupt again, whatever the parent left us.

    A command started in the background of a non-interactive shell (``cotrainctl run &`` in a
    script) inherits SIGINT ignored, so ``kill -INT`` would never stop it cleanly.
    """
    signal.signal(signal.SIGINT, signal.default_int_handler)


def debug_enabled() -> bool:
    return os.environ.get("COTRAINCTL_DEBUG", "") not in ("", "0") or "--debug" in sys.argv


def _store_fault_exit(exc: BaseException) -> int | None:
    """For a locked store or a full disk: print the fix and return exit code 4, else None."""
    from cotrainctl.cli.console import err
    from cotrainctl.runners.faults import store_fault, store_fault_advice

    cause = store_fault(exc)
    if cause is None:
        return None
    if not isinstance(exc, CotrainError):
        err.print(f"error: {cause}", markup=False, highlight=False)
    err.print(f"fix: {store_fault_advice(cause)}", markup=False, highlight=False)
    return EXIT_STORE_UNAVAILABLE


def _stdout_closed_by_reader() -> bool:
    """Whether click ended the command because stdout's reader went away: on a broken pipe it
    wraps ``sys.stdout`` in a ``PacifyFlushWrapper`` and exits 1."""
    return type(sys.stdout).__name__ == "PacifyFlushWrapper"


def handle_errors(app: Any) -> int:
    """Run the typer app; turn project errors into a message and an exit code."""
    if "--debug" in sys.argv:
        sys.argv.remove("--debug")
        os.environ["COTRAINCTL_DEBUG"] = "1"
    try:
        # without standalone mode click returns a command's typer.Exit code instead of exiting
        code = app(standalone_mode=False)
    except CotrainError as exc:
        if debug_enabled():
            raise
        from rich.markup import escape

        from cotrainctl.cli.console import err

        err.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, markup=True)
        return _store_fault_exit(exc) or exc.exit_code
    except KeyboardInterrupt:
        from cotrainctl.cli.console import err

        err.print("interrupted")
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader of stdout went away (| head): cli.app.main ends
        raise
    except OSError as exc:  # a full or read-only disk under the store or a report folder
        if debug_enabled():
            raise
        code = _store_fault_exit(exc)
        if code is None:
            raise
        return code
    except SystemExit as exc:
        if _stdout_closed_by_reader():
            raise BrokenPipeError(32, "Broken pipe") from None
        return int(exc.code or 0)
    except Exception as exc:  # click usage errors and the like
        import click
        import typer

        # newer typer raises its own copies of click's exceptions (typer.TyperException)
        if isinstance(exc, (click.exceptions.Exit, typer.Exit)):
            return int(exc.exit_code)
        if isinstance(exc, (click.ClickException, typer.TyperException)) and \
                hasattr(exc, "show"):
            exc.show()
            return EXIT_USAGE
        if isinstance(exc, (click.exceptions.Abort, typer.Abort)):
            from cotrainctl.cli.console import err

            err.print("aborted")
            return EXIT_INTERRUPTED
        raise
    return code if isinstance(code, int) else EXIT_OK


ARTIFACTS_HELP = ("Folder for the artifacts, work folders and logs of a database URL store "
                  "(--store URL), recorded in the store when it is created; later commands "
                  "find it there. A folder store keeps its files in its own folder.")


def add_artifacts_option(app: Any) -> None:
    """Give every command of ``app`` that takes ``--store`` an ``--artifacts DIR`` beside it.

    The command then receives ``store`` as a :class:`~cotrainctl.store.db.StoreLocation`
    that carries the folder, which ``Store.open`` and ``resolve_store`` read; commands need no
    parameter of their own. Commands of sub-apps (``cotrainctl store …``) get it too.
    """
    for info in app.registered_commands:
        if info.callback is not None:
            info.callback = _with_artifacts_option(info.callback)
    for group in app.registered_groups:
        if group.typer_instance is not None:
            add_artifacts_option(group.typer_instance)


def _with_artifacts_option(command: Any) -> Any:
    """``command`` with an ``artifacts`` option after its ``store`` parameter (idempotent)."""
    import functools
    import inspect
    from pathlib import Path
    from typing import Annotated

    import typer

    signature = inspect.signature(command, eval_str=True)
    if "store" not in signature.parameters or "artifacts" in signature.parameters:
        return command
    option = inspect.Parameter(
        "artifacts", inspect.Parameter.POSITIONAL_OR_KEYWORD, default=None,
        annotation=Annotated[Path | None, typer.Option(
            "--artifacts", metavar="DIR", help=ARTIFACTS_HELP, show_default=False)])
    parameters = []
    for parameter in signature.parameters.values():
        parameters.append(parameter)
        if parameter.name == "store":
            parameters.append(option)

    @functools.wraps(command)
    def with_artifacts(*args: Any, **kwargs: Any) -> Any:
        artifacts = kwargs.pop("artifacts", None)
        if artifacts is not None:
            from cotrainctl.store.db import StoreLocation  # SQLAlchemy: not to build --help

            kwargs["store"] = StoreLocation(kwargs.get("store"), artifacts)
        return command(*args, **kwargs)

    with_artifacts.__signature__ = signature.replace(parameters=parameters)  # type: ignore[attr-defined]
    with_artifacts.__annotations__ = {p.name: p.annotation for p in parameters
                                      if p.annotation is not inspect.Parameter.empty}
    return with_artifacts


def reflow_help(text: str) -> str:
    """A docstring as help text: each paragraph one line, so that rich wraps it to the terminal.

    Docstrings break lines at the source's width; typer keeps those breaks, so help at another
    width broke sentences midway. Paragraphs (blank-line separated) are joined into one line
    each; a paragraph that starts with ``\\b``, or has indented or bulleted lines, keeps its
    line breaks.
    """
    import inspect

    paragraphs = []
    for paragraph in inspect.cleandoc(text).split("\n\n"):
        lines = paragraph.split("\n")
        verbatim = paragraph.startswith("\b") or any(
            line[:1].isspace() or line.lstrip().startswith(("- ", "* ", "• "))
            for line in lines[1:])
        paragraphs.append(paragraph if verbatim else " ".join(line.strip() for line in lines))
    return "\n\n".join(paragraphs)


def reflow_command_help(app: Any) -> None:
    """Give every command and group of ``app`` its help text reflowed (:func:`reflow_help`)."""
    for info in app.registered_commands:
        text = info.help or (info.callback.__doc__ if info.callback is not None else None)
        if text:
            info.help = reflow_help(text)
    for group in app.registered_groups:
        if group.typer_instance is not None:
            instance_info = group.typer_instance.info
            if isinstance(group.help, str):
                group.help = reflow_help(group.help)
            elif isinstance(instance_info.help, str):
                instance_info.help = reflow_help(instance_info.help)
            reflow_command_help(group.typer_instance)
