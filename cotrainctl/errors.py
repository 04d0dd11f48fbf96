"""The project's exception hierarchy. Every message says what was wrong, where, and what is allowed."""

from __future__ import annotations

import os
import re

#: exit code when the store stayed unwritable (locked by another process, disk full): running
#: work was stopped and nothing finished was lost; the same command resumes
EXIT_STORE_UNAVAILABLE = 4


class CotrainError(Exception):
    """Base class of every error cotrainctl raises on purpose."""

    exit_code: int = 1
    #: a task that raises it fails the same way on every attempt: it is failed at once, not
    #: retried (``tasks.execute.permanent_reason``); False: it may pass on a retry
    permanent: bool = False


class UsageError(CotrainError):
    """Bad input from the user: a recipe, a flag, a path. The CLI exits with code 2.

    Raised by a task (a missing dataset, a corrupt checkpoint, a bad initial-condition file),
    it is a permanent failure: the task is not retried.
    """

    exit_code = 2
    permanent = True


def env_choice(name: str, choices: tuple[str, ...]) -> str:
    """``$name``, stripped and lower-cased: the first of ``choices`` when unset or empty, and a
    :class:`UsageError` naming the variable, the allowed values and the value otherwise."""
    value = os.environ.get(name, "").strip().lower() or choices[0]
    if value not in choices:
        raise UsageError(f"${name} must be one of {', '.join(choices)}; "
                         f"got {os.environ[name]!r}")
    return value


class RecipeError(UsageError):
    """A recipe that cannot be loaded. Holds one message per problem found."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        super().__init__("\n".join(f"• {p}" for p in self.problems))


class DatasetError(UsageError):
    """A dataset on disk that does not have the layout cotrainctl expects."""


class StoreError(CotrainError):
    """The store could not be read or written (schema mismatch, unreachable database, …)."""


class NoStoreError(UsageError):
    """A location that holds no initialised cotrainctl store (and was not to be made one)."""


class ReadOnlyStoreError(UsageError):
    """A command that writes, pointed at a store this process cannot write. Exit code 2."""


class StoreDamagedError(StoreError):
    """The store's database fails its integrity check (damaged pages). Exit code 4."""

    exit_code = EXIT_STORE_UNAVAILABLE


class TaskError(CotrainError):
    """A task kind failed while doing its work, having found what is wrong with its params or
    inputs (a missing input, data of the wrong shape, a setting its inputs cannot satisfy).

    Permanent: the task is failed at once, not retried, unless the chain of causes holds an
    I/O error (``raise TaskError(...) from oserror``), which may pass on a retry. A kind raises
    a plain exception (``RuntimeError``, ``OSError``, ``TimeoutError``) for a problem a retry
    may fix.
    """

    permanent = True


class PermanentTaskError(TaskError):
    """A task failure that no retry can fix: bad configuration, a missing or corrupt input.

    A kind may raise it itself; :func:`cotrainctl.tasks.execute.execute` also raises it, from
    the original exception, for every failure it classifies as permanent, with a last line
    made by :func:`permanent_line` (``(task <id>) permanent: not retried (<reason>)``) that the
    coordinator finds in a failure message from any runner (:func:`permanent_tasks`) and that
    stays in the task's recorded error (:func:`is_permanent`).
    """

    def __init__(self, message: str, *, reason: str = "") -> None:
        self.reason = reason
        super().__init__(message)


#: what marks a failure that was not retried, in failure messages and recorded task errors
PERMANENT_MARK = "permanent: not retried"
_PERMANENT_RE = re.compile(r"\(task ([0-9A-Za-z_.-]+)\) " + re.escape(PERMANENT_MARK))


def permanent_line(task_id: str, reason: str) -> str:
    """The line that marks task ``task_id``'s failure as permanent, saying why."""
    return f"(task {task_id}) {PERMANENT_MARK} ({reason})"


def permanent_tasks(message: str | None) -> list[str]:
    """Task ids that a failure message marks as failed permanently (:func:`permanent_line`)."""
    return list(dict.fromkeys(_PERMANENT_RE.findall(message or "")))


def is_permanent(error: str | None) -> bool:
    """Whether a task's recorded error marks a permanent failure (one that was not retried)."""
    return bool(_PERMANENT_RE.search(error or ""))


class RunnerError(CotrainError):
    """A runner could not submit, poll or cancel work (e.g. the scheduler is unreachable)."""


class RunnerUnavailable(RunnerError):
    """The scheduler is briefly unreachable; callers retry instead of failing tasks."""
