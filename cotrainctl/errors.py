"""The project's exception hierarchy. Every message says what was wrong, where, and what is allowed."""

from __future__ import annotations

#: exit code when the store stayed unwritable (locked by another process, disk full): running
#: work was stopped and nothing finished was lost; the same command resumes
EXIT_STORE_UNAVAILABLE = 4


class CotrainError(Exception):
    """Base class of every error cotrainctl raises on purpose."""

    exit_code: int = 1


class UsageError(CotrainError):
    """Bad input from the user: a recipe, a flag, a path. The CLI exits with code 2."""

    exit_code = 2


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
    """A task kind failed while doing its work."""


class RunnerError(CotrainError):
    """A runner could not submit, poll or cancel work (e.g. the scheduler is unreachable)."""


class RunnerUnavailable(RunnerError):
    """The scheduler is briefly unreachable; callers retry instead of failing tasks."""
