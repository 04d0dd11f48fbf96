"""Store and disk faults worth waiting out, and what to do about them, in words.

The coordinator retries a write that failed with one of them (a locked database, a full disk)
with backoff before it gives up; the CLI names the cause and the fix when it does.
"""

from __future__ import annotations

import errno
import os

from sqlalchemy.exc import OperationalError

from cotrainctl.errors import StoreError

_DISK_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO}


def store_fault(exc: BaseException) -> str | None:
    """A short cause if ``exc`` is a store or disk fault worth waiting out, else None."""
    if isinstance(exc, StoreError):  # the store's own wrapper: judge what it wraps
        inner = exc.__cause__ or exc.__context__
        return store_fault(inner) if inner is not None else None
    if isinstance(exc, OperationalError):
        text = str(getattr(exc, "orig", exc)) or type(exc).__name__
        return text.splitlines()[0]
    if isinstance(exc, OSError) and exc.errno in _DISK_ERRNOS:
        return f"{os.strerror(exc.errno or 0)} ({exc.filename or 'the store folder'})"
    return None


def store_fault_advice(cause: str) -> str:
    """What to do about a store fault, in words."""
    lowered = cause.lower()
    if "locked" in lowered or "busy" in lowered:
        return ("another process holds the store's write lock (a long `sqlite3` session, a "
                "backup, a stuck coordinator): end it, then run the same command again")
    if "full" in lowered or "no space" in lowered or "quota" in lowered:
        return ("the disk of the store is full: free space (`cotrainctl store du`, then "
                "`cotrainctl store gc`), then run the same command again")
    return "check that the store is reachable and writable, then run the same command again"
