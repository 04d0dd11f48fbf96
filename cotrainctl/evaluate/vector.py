"""Environment worker processes for vectorized rollouts.

Each :class:`EnvWorker` runs one environment (and its :class:`~cotrainctl.evaluate.rollout.
TrialRunner`) in a process of its own, started with the ``spawn`` context so that Drake, the
renderer and torch never cross a ``fork``. The parent sends ``start`` (a trial) and ``execute``
(an action chunk) commands and gets back either the trial's result or its next stacked
observation. Camera images do not travel through the pipe: the worker writes them into a
:mod:`multiprocessing.shared_memory` block that the parent allocates (and unlinks) on the
worker's first request, and only their layout is pickled.

A worker is single-threaded (``OMP_NUM_THREADS``, ``LP_NUM_THREADS`` and friends are 1 in its
environment, torch gets one thread when it is imported), ignores SIGINT (the parent decides
what Ctrl-C means), and ends itself within a fraction of a second when its parent is gone —
SIGTERM or SIGKILL of the parent never leaves an orphan. A worker that dies or raises surfaces as :class:`RolloutWorkerError` in
the parent, with its exit code or traceback, instead of a hang.
"""

from __future__ import annotations

import os
import signal
import threading
import time
import traceback
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from multiprocessing import connection as mp_connection
from multiprocessing import get_context
from multiprocessing.shared_memory import SharedMemory
from typing import Any

#: environment variables a worker starts with: one thread for every numeric library and for
#: Mesa's software rasterizer (llvmpipe, which renders the cameras where there is no GPU and
#: otherwise starts one thread per core in every worker)
WORKER_THREAD_ENV: dict[str, str] = {
    "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
    "DRAKE_NUM_THREADS": "1", "VTK_SMP_MAX_THREADS": "1", "LP_NUM_THREADS": "1",
}
#: observation keys sent through shared memory instead of the pipe
IMAGE_KEYS: tuple[str, ...] = ("overhead_camera", "wrist_camera")
#: how often a worker checks that its parent still exists (seconds)
PARENT_CHECK_S = 0.1
#: how long :meth:`EnvWorker.close` waits for a worker to exit before terminating it
CLOSE_GRACE_S = 3.0
#: the exit status of a worker that found its parent gone
EXIT_ORPHANED = 70

_COMMANDS = frozenset({"start", "execute"})
_environment_lock = threading.Lock()


class RolloutWorkerError(RuntimeError):
    """An environment worker process failed; the message carries its traceback or exit code."""


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask, else ``os.cpu_count()``)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


@contextmanager
def _single_threaded_environment() -> Iterator[None]:
    """Set :data:`WORKER_THREAD_ENV` while a worker is spawned (it inherits the environment).

    The numeric libraries read these variables when they load, before any code of the worker
    runs, so they must be in the environment the worker starts with.
    """
    with _environment_lock:
        saved = {key: os.environ.get(key) for key in WORKER_THREAD_ENV}
        os.environ.update(WORKER_THREAD_ENV)
        try:
            yield
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


# -- the worker process ---------------------------------------------------------------------------

def _watch_parent(parent_pid: int) -> None:
    """End this process as soon as ``parent_pid`` is no longer its parent (it died)."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_CHECK_S)
        os._exit(EXIT_ORPHANED)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _limit_torch_threads() -> None:
    import sys

    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


class _WorkerImages:
    """The worker's side of the image channel: writes camera arrays into shared memory."""

    def __init__(self, conn: Any) -> None:
        self._conn = conn
        self._shm: SharedMemory | None = None

    def reply(self, obs: Mapping[str, Any]) -> None:
        """Send a stacked observation: small arrays pickled, images through shared memory."""
        import numpy as np

        small = {key: value for key, value in obs.items() if key not in IMAGE_KEYS}
        images = [(key, np.ascontiguousarray(obs[key])) for key in IMAGE_KEYS if key in obs]
        layout, offset = [], 0
        for key, array in images:
            layout.append((key, array.shape, array.dtype.str, offset))
            offset += array.nbytes
        if images and (self._shm is None or self._shm.size < offset):
            self._attach(offset)
        for (_, array), (_, shape, dtype, start) in zip(images, layout, strict=True):
            assert self._shm is not None  # attached above
            target = np.ndarray(shape, dtype=dtype, buffer=self._shm.buf, offset=start)
            target[...] = array
            del target
        self._conn.send(("obs", small, tuple(layout)))

    def _attach(self, nbytes: int) -> None:
        self._conn.send(("alloc", nbytes))
        message = self._conn.recv()
        if message[0] != "shm":  # the parent is closing us instead
            raise EOFError
        self.close()
        self._shm = SharedMemory(name=message[1])

    def close(self) -> None:
        if self._shm is not None:
            self._shm.close()
            self._shm = None


def worker_main(conn: Any, env_factory: Any, config: Any, n_obs_steps: int,
                parent_pid: int) -> None:
    """Entry point of an environment worker: serve start/execute commands until 'close'."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _watch_parent(parent_pid)
    env = None
    images = _WorkerImages(conn)
    try:
        _limit_torch_threads()
        from cotrainctl.evaluate.rollout import TrialRunner

        env = env_factory()
        _limit_torch_threads()  # the factory may have imported torch
        runner = TrialRunner(env, config, n_obs_steps)
        conn.send(("ready", os.getpid()))
        while True:
            command, payload = conn.recv()
            if command == "close":
                break
            if command not in _COMMANDS:
                raise ValueError(f"unknown worker command {command!r}")
            reply = getattr(runner, command)(payload)
            if isinstance(reply, dict):
                images.reply(reply)
            else:
                conn.send(("ok", reply))
    except (EOFError, BrokenPipeError):
        pass  # the parent went away or closed the pipe: nothing to report to
    except Exception:  # noqa: BLE001 - the parent re-raises it with the traceback
        try:
            conn.send(("error", traceback.format_exc()))
        except OSError:
            pass
    finally:
        images.close()
        if env is not None:
            env.close()
        conn.close()


# -- the parent's handle on a worker --------------------------------------------------------------

class EnvWorker:
    """One environment in a spawned worker process, driven by commands over a pipe."""

    def __init__(self, env_factory: Any, config: Any, n_obs_steps: int,
                 context: Any = None) -> None:
        context = context or get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(
            target=worker_main, args=(child, env_factory, config, n_obs_steps, os.getpid()),
            daemon=True, name="cotrainctl-env")
        with _single_threaded_environment():
            self._process.start()
        child.close()
        self._shm: SharedMemory | None = None
        self._retired: list[SharedMemory] = []

    @property
    def pid(self) -> int | None:
        """The worker's process id."""
        return self._process.pid

    @property
    def connection(self) -> Any:
        """The pipe end to wait on (:func:`wait_any`)."""
        return self._conn

    def wait_ready(self) -> None:
        """Block until the worker has built its environment (raise if it could not)."""
        message = self._recv()
        if message[0] == "error":
            raise RolloutWorkerError(f"environment worker failed:\n{message[1]}")
        if message[0] != "ready":
            raise RolloutWorkerError(f"environment worker sent {message[0]!r} before 'ready'")

    def send(self, command: str, payload: Any) -> None:
        """Send a command (``start`` with a trial spec, ``execute`` with an action chunk)."""
        try:
            self._conn.send((command, payload))
        except (BrokenPipeError, OSError):
            raise self._died() from None

    def receive(self) -> Any:
        """The reply to the last command: a trial result or a stacked observation."""
        while True:
            message = self._recv()
            status = message[0]
            if status == "alloc":
                self._allocate(int(message[1]))
            elif status == "obs":
                return self._observation(message[1], message[2])
            elif status == "ok":
                return message[1]
            elif status == "error":
                raise RolloutWorkerError(f"environment worker failed:\n{message[1]}")
            else:
                raise RolloutWorkerError(f"environment worker sent an unknown reply {status!r}")

    def _recv(self) -> Any:
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            raise self._died() from None

    def _died(self) -> RolloutWorkerError:
        self._process.join(timeout=2)
        code = self._process.exitcode
        how = (f"was killed by signal {-code}" if code is not None and code < 0
               else f"exited with code {code}" if code is not None else "closed its pipe")
        return RolloutWorkerError(f"environment worker (pid {self._process.pid}) {how} "
                                  f"unexpectedly")

    def _allocate(self, nbytes: int) -> None:
        if self._shm is not None:
            self._retired.append(self._shm)
        self._shm = SharedMemory(create=True, size=max(1, nbytes))
        self.send("shm", self._shm.name)

    def _observation(self, small: dict[str, Any], layout: Sequence[tuple[Any, ...]],
                     ) -> dict[str, Any]:
        import numpy as np

        obs = dict(small)
        for key, shape, dtype, offset in layout:
            assert self._shm is not None  # the worker asked for it before writing
            count = int(np.prod(shape))
            buffer = self._shm.buf
            assert buffer is not None  # an open segment
            view = np.frombuffer(buffer, dtype=dtype, count=count, offset=offset)
            obs[key] = view.reshape(shape).copy()
            del view
        return obs

    def close(self) -> None:
        """Stop the worker (politely, then SIGTERM, then SIGKILL) and free its shared memory."""
        try:
            self._conn.send(("close", None))
        except (BrokenPipeError, OSError):
            pass
        self._process.join(timeout=CLOSE_GRACE_S)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=CLOSE_GRACE_S)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()
        self._conn.close()
        for shm in [*self._retired, *([self._shm] if self._shm is not None else [])]:
            shm.close()
            try:
                shm.unlink()
            except FileNotFoundError:
                pass
        self._shm, self._retired = None, []


def start_workers(count: int, env_factory: Any, config: Any, n_obs_steps: int,
                  ) -> list[EnvWorker]:
    """Spawn ``count`` workers and wait until each has built its environment.

    All are started before any is waited for, so the environments are built in parallel; if one
    fails, every worker is stopped and the error is raised.
    """
    workers: list[EnvWorker] = []
    try:
        for _ in range(count):
            workers.append(EnvWorker(env_factory, config, n_obs_steps))
        for worker in workers:
            worker.wait_ready()
    except BaseException:
        for worker in workers:
            worker.close()
        raise
    return workers


def wait_any(workers: Mapping[int, EnvWorker], timeout: float | None = None) -> list[int]:
    """The keys of ``workers`` with a reply (or an EOF) to read; waits at most ``timeout``.

    The workers' process sentinels are watched too, so a worker that died while a descendant
    still holds its pipe open is reported (its ``receive`` raises) instead of waited on forever.
    """
    by_object: dict[Any, int] = {}
    for key, worker in workers.items():
        by_object[worker.connection] = key
        by_object[worker._process.sentinel] = key
    ready = mp_connection.wait(list(by_object), timeout=timeout)
    keys = {by_object[obj] for obj in ready}
    for key in list(keys):
        worker = workers[key]
        if not worker.connection.poll() and worker._process.exitcode is not None:
            raise worker._died()
        if not worker.connection.poll():
            keys.discard(key)
    return sorted(keys)
