"""Atomic file writes: a reader sees the old file or the new one, never a torn one.

Every write goes to a temporary file in the destination's folder (same file system, so the
rename is atomic), is optionally fsynced, and is renamed over the destination with
:func:`os.replace`. A failure before the rename removes the temporary file and leaves the
destination as it was. Temporary names end in ``.tmp`` (``.<name>.<random>.tmp``), the suffix
the executor's manifest skips and removes, so a writer killed before its rename leaves nothing
that is published. A neutral core module: any package may import it.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | Path, *, fsync: bool = False,
                keep_suffix: bool = False) -> Iterator[Path]:
    """A temporary path next to ``path``; renamed over ``path`` when the block ends cleanly.

    The block writes the temporary path however it likes (``np.save``, an open file …).
    ``fsync=True`` flushes the file to disk before the rename. The temporary file gets the
    permissions a new file would (``0o666`` less the umask). ``keep_suffix=True`` ends its
    name in the destination's suffix (``.<stem>.<random>.tmp.png``) for writers that choose a
    format by it (``Image.save``); use it outside task output folders only.
    """
    path = Path(path)
    suffix = f".tmp{path.suffix}" if keep_suffix else ".tmp"
    handle, temp = tempfile.mkstemp(prefix=f".{path.name if not keep_suffix else path.stem}.",
                                    suffix=suffix, dir=path.parent)
    os.close(handle)
    temp_path = Path(temp)
    try:
        os.chmod(temp_path, 0o666 & ~_umask())
        yield temp_path
        if fsync:
            with open(temp_path, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(temp_path, path)
    except BaseException:
        temp_path.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes, *, fsync: bool = False) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path, fsync=fsync) as temp:
        temp.write_bytes(data)


def atomic_write_text(path: str | Path, text: str, *, fsync: bool = False,
                      encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode(encoding), fsync=fsync)


def atomic_write_json(path: str | Path, value: Any, *, fsync: bool = False,
                      indent: int | None = None, sort_keys: bool = False) -> None:
    """Write ``value`` as JSON to ``path`` atomically."""
    atomic_write_text(path, json.dumps(value, indent=indent, sort_keys=sort_keys), fsync=fsync)
