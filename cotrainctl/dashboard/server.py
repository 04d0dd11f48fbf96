"""Running the dashboard: open the store read-only, bind the socket, serve until Ctrl-C."""

from __future__ import annotations

import signal
import socket
import threading
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from cotrainctl.dashboard.config import WHERE, DashboardConfig, is_loopback
from cotrainctl.errors import UsageError
from cotrainctl.store.db import DB_FILE, DEFAULT_STORE, Store, resolve_store

#: ``Host`` names a browser uses for a dashboard on loopback (any other is refused, 400)
LOOPBACK_NAMES = ["127.0.0.1", "localhost", "::1", "[::1]"]


def _database_file(location: str | Path | None) -> Path | None:
    """The SQLite file of ``--store DIR`` or ``--store sqlite:///FILE``; None for other URLs."""
    text = str(location) if location is not None else str(DEFAULT_STORE)
    if "://" not in text:
        return Path(text) / DB_FILE
    if text.startswith("sqlite:///"):
        return Path(text[len("sqlite:///"):].split("?", 1)[0])
    return None


def open_store(location: str | Path | None) -> Store:
    """An existing store, opened without writing anything to it.

    It is never created, migrated, or given a folder: a missing SQLite file is a usage error,
    and the folder of a URL store is the one it recorded (``resolve_store`` only reads).
    ``location`` may carry ``--artifacts`` (a ``StoreLocation``).
    """
    database = _database_file(location)
    if database is not None and not database.is_file():
        raise UsageError(f"{WHERE}: --store {location or DEFAULT_STORE}: no store there (no "
                         f"{database}); give the folder or URL of an existing store (cotrainctl "
                         "run makes one)")
    url, layout = resolve_store(location)
    return Store(url, layout, migrate=False, create=False)


def bind_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (port 0: a free one); a clear error if taken."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise UsageError(f"{WHERE}: --host {host!r}: cannot resolve it ({exc.strerror})") from None
    family, _, _, _, address = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(address)
    except OSError as exc:
        sock.close()
        raise UsageError(f"{WHERE}: --port {port}: cannot listen on {host}:{port} "
                         f"({exc.strerror}); choose another port (--port 0 picks a free one)"
                         ) from None
    sock.listen(128)
    return sock


def _terminate_as_interrupt(_signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def serve(config: DashboardConfig, location: str | Path | None = None,
          announce: Callable[[str], None] = print) -> None:
    """Serve the dashboard of the store at ``location`` (``--store``) until interrupted.

    Ctrl-C and SIGTERM stop the server gracefully (uvicorn finishes the requests in flight,
    then re-raises the signal, which the CLI turns into exit code 130).
    """
    import uvicorn

    from cotrainctl.dashboard.app import create_app

    config.check_bind()
    db = open_store(location)
    sock = bind_socket(config.host, config.port)
    port = sock.getsockname()[1]
    bound = config.model_copy(update={"port": port})
    app = create_app(db, token=config.token, poll_s=config.poll_s, store_label=db.url,
                     allowed_hosts=LOOPBACK_NAMES if is_loopback(config.host) else None)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False,
                                           lifespan="on", timeout_graceful_shutdown=5))
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate_as_interrupt)
    announce(f"dashboard of {db.url} at {bound.url}"
             + (" (open it once with ?token=YOUR_TOKEN)" if config.token else "")
             + "; Ctrl-C stops it")
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
        db.dispose()
        announce("dashboard stopped")
