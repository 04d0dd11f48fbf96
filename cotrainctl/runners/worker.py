"""A local worker process: reads work items (JSON lines) on stdin, runs them, answers on stdout.

While a task runs, file descriptors 1 and 2 point at the task's log file, so everything the
task prints — including from C extensions — lands in its log; answers go to a private copy of
the original stdout. The worker dies with its coordinator (``PR_SET_PDEATHSIG``), so a
``kill -9`` of the coordinator never leaves a task running unsupervised. It ignores SIGINT: on
Ctrl-C the coordinator decides what happens to running tasks.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import sys
import traceback
from pathlib import Path

PR_SET_PDEATHSIG = 1
#: the coordinator's pid, set by the local runner when it starts a worker
PARENT_PID_ENV = "COTRAINCTL_PARENT_PID"


def die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent exits (no-op elsewhere)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass


def parent_gone(expected: int | None, current: int) -> bool:
    """Whether the process that started this worker has exited (we were re-parented).

    Compares the parent pid now with the one the coordinator recorded when it started us, so a
    coordinator that is itself pid 1 (a container's entrypoint) keeps its workers. Without a
    recorded pid nothing can be told apart and the worker keeps running.
    """
    return expected is not None and current != expected


def _expected_parent() -> int | None:
    text = os.environ.get(PARENT_PID_ENV, "")
    return int(text) if text.isdigit() else None


def _redirect(log_path: str) -> int:
    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    return fd


def serve() -> None:
    die_with_parent()
    if parent_gone(_expected_parent(), os.getppid()):  # it died before we armed the signal
        sys.exit(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    answers = os.fdopen(os.dup(1), "w", buffering=1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    # the code version is read now, once: a worker imports a task's modules at its first task
    # of that kind and keeps them, so what it records is the tree it started from (a tree
    # edited under a running study is not what its workers run)
    import cotrainctl.version  # noqa: F401
    from cotrainctl.tasks.execute import WorkItem, execute
    from cotrainctl.tasks.registry import load_plugins

    load_plugins()
    answers.write(json.dumps({"ready": os.getpid()}) + "\n")
    for line in sys.stdin:
        if not line.strip():
            continue
        item = WorkItem.model_validate_json(line)
        _redirect(item.log_path)
        try:
            print(f"[cotrainctl] task {item.task_id} ({item.kind}) attempt {item.attempt} "
                  f"pid {os.getpid()}", flush=True)
            summary = execute(item)
            answer = {"task_id": item.task_id, "attempt": item.attempt, "ok": True,
                      "summary": summary}
        except BaseException as exc:  # report everything; the coordinator decides
            traceback.print_exc()
            sys.stderr.flush()
            answer = {"task_id": item.task_id, "attempt": item.attempt, "ok": False,
                      "error": f"{exc.__class__.__name__}: {exc}"}
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        answers.write(json.dumps(answer) + "\n")


if __name__ == "__main__":
    serve()
