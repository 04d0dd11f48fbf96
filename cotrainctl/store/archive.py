"""``sweep archive`` and ``sweep restore``: a sweep's rows (JSON) and published files in a tarball.

:func:`write_archive` writes them; :func:`restore_archive` loads an archive into another store
after checking every row (:func:`check_archive_rows`) and every member, and inserts the rows
through :func:`cotrainctl.store.writes.insert_archive_rows`.
"""

from __future__ import annotations

import io
import json
import lzma
import math
import os
import shutil
import tarfile
import time
import types
import typing
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from sqlalchemy import JSON, Boolean, Float, Integer, String, UniqueConstraint, select
from sqlalchemy.orm import Mapped, Session

from cotrainctl.errors import UsageError
from cotrainctl.store.db import Store
from cotrainctl.store.lifecycle import (
    RESTORE_PREFIX,
    Progress,
    is_task_id,
    logs_of,
    remove_folder,
    sweep_tasks_with_records,
)
from cotrainctl.store.models import (
    CellModel,
    CellTaskModel,
    SweepModel,
    SweepTaskModel,
    TaskModel,
    TaskState,
    table,
)
from cotrainctl.store.queries import chunks, find_sweep
from cotrainctl.store.writes import (
    TASK_TABLES,
    insert_archive_rows,
)
from cotrainctl.workdir import (
    MANIFEST_FILE,
    read_manifest,
    verify_manifest,
)

ARCHIVE_FORMAT = "cotrainctl-sweep-archive"
ARCHIVE_VERSION = 1
ARCHIVE_ROWS = "sweep.json"


# -- sweeps: archive and restore -----------------------------------------------------------------
def _rows(session: Session, model: Any, column: Any, ids: Iterable[Any]) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for part in chunks(sorted(ids)):
        rows.extend(dict(r._mapping) for r in session.execute(
            select(table(model)).where(column.in_(part))))
    return rows


def archive_rows(session: Session, name: str) -> dict[str, Any]:
    """Every row of sweep ``name`` (its tasks and theirs) as JSON-ready data."""
    sweep = find_sweep(session, name)
    ids = sweep_tasks_with_records(session, sweep.id)
    cells = [dict(r._mapping) for r in session.execute(
        select(table(CellModel)).where(CellModel.sweep_id == sweep.id))]
    data: dict[str, Any] = {
        "format": ARCHIVE_FORMAT, "version": ARCHIVE_VERSION,
        "sweep": dict(session.execute(select(table(SweepModel))
                                      .where(SweepModel.id == sweep.id)).one()._mapping),
        "sweep_tasks": list(session.scalars(select(SweepTaskModel.task_id)
                                            .where(SweepTaskModel.sweep_id == sweep.id))),
        "cells": cells,
        "cell_tasks": _rows(session, CellTaskModel, CellTaskModel.cell_id,
                            [c["id"] for c in cells]),
        "tasks": _rows(session, TaskModel, TaskModel.id, ids),
    }
    for model in TASK_TABLES:
        data[model.__tablename__] = _rows(session, model, model.task_id, ids)  # type: ignore[attr-defined]
    return data


@dataclass
class ArchiveSummary:
    tasks: int
    published: int
    files: int
    bytes: int


def archive_contents(store: Store, name: str) -> tuple[dict[str, Any], list[tuple[str, Path]]]:
    """(rows, [(name in the tarball, file on disk)]) of sweep ``name``."""
    with store.session(readonly=True) as session:
        rows = archive_rows(session, name)
    members: list[tuple[str, Path]] = []
    layout = store.layout
    for task in rows["tasks"]:
        if task["state"] != TaskState.SUCCEEDED:
            continue
        folder = layout.artifact_dir(task["kind"], task["id"])
        manifest = read_manifest(folder)
        if manifest is None:
            continue
        for rel in [*sorted(manifest["files"]), MANIFEST_FILE]:
            members.append((f"artifacts/{task['kind']}/{task['id']}/{rel}", folder / rel))
        for log in logs_of(layout, task["id"]):
            members.append((f"logs/{task['id'][:2]}/{log.name}", log))
    return rows, members


def write_archive(store: Store, name: str, output: Path,
                  progress: Progress | None = None) -> ArchiveSummary:
    """Write sweep ``name`` (rows + published files + logs) to the tarball ``output``.

    Written as ``<output>.partial`` and renamed into place, so a failed archive leaves nothing.
    """
    rows, members = archive_contents(store, name)
    partial = output.with_name(output.name + ".partial")
    total = 0
    try:
        with tarfile.open(partial, "w") as tar:
            payload = json.dumps(rows, indent=1, default=str).encode()
            info = tarfile.TarInfo(ARCHIVE_ROWS)
            info.size, info.mtime = len(payload), int(time.time())
            tar.addfile(info, io.BytesIO(payload))
            for done, (arcname, path) in enumerate(members, start=1):
                tar.add(path, arcname=arcname, recursive=False)
                total += path.stat().st_size
                if progress is not None:
                    progress(done, len(members))
        os.replace(partial, output)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    published = sum(1 for t in rows["tasks"] if t["state"] == TaskState.SUCCEEDED)
    return ArchiveSummary(len(rows["tasks"]), published, len(members), total)


# -- sweeps: reading an archive (every row checked before anything is touched) -------------------
#: the largest rows member (and staged manifest) read: far above any real sweep's rows
MAX_ROWS_BYTES = 256 << 20
#: the deepest nesting of the rows document (document → table → row → a JSON column's value)
MAX_ROWS_DEPTH = 100
#: the tables of an archive, by the key their rows are listed under
ARCHIVE_TABLES: dict[str, type[Any]] = {
    "tasks": TaskModel, "cells": CellModel, "cell_tasks": CellTaskModel,
    **{model.__tablename__: model for model in TASK_TABLES},  # type: ignore[attr-defined]
}
#: columns ``insert_archive_rows`` drops (the target store numbers these rows itself)
_DROPPED = {"sweeps": {"id"}, "attempts": {"id"}, "metrics": {"id"}}
#: columns it replaces (the cells of the restored sweep get the new sweep's id)
_REPLACED = {"cells": {"sweep_id"}}
#: columns it needs although the table would number them (cell ids link the cell_tasks rows)
_NEEDED = {"cells": {"id"}}
_INT64 = 1 << 63
#: what a read or decompression error of an archive can be (besides an OSError without errno)
_ARCHIVE_ERRORS = (tarfile.TarError, EOFError, zlib.error, lzma.LZMAError)


def _bad(path: Path, where: str, field: str | None, problem: str) -> UsageError:
    """The error naming the archive, the row (``tasks[3]``) and the field."""
    what = f"{where}: field '{field}'" if field is not None else where
    return UsageError(f"{path}: {what}: {problem} (not a sweep archive cotrainctl wrote, or "
                      "altered since)")


def _not_archive(path: Path, why: str) -> UsageError:
    return UsageError(f"{path}: not a sweep archive written by cotrainctl sweep archive ({why})")


def _too_deep(value: Any, limit: int) -> bool:
    """Whether lists/objects nest deeper than ``limit`` (walked without recursion)."""
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else item \
            if isinstance(item, list) else None
        if children is None:
            continue
        if depth > limit:
            return True
        stack.extend((child, depth + 1) for child in children)
    return False


def _safe_name(name: object) -> bool:
    """A single path component that stays in its folder."""
    return isinstance(name, str) and name not in ("", ".", "..") and "/" not in name \
        and "\\" not in name and "\x00" not in name


def _relative_path_problem(value: str) -> str | None:
    """Why ``value`` is not a relative path below its folder (None when it is)."""
    if not value or value.startswith("/") or "\x00" in value or "\\" in value:
        return f"{value!r} is not a relative path"
    if ".." in value.split("/"):
        return f"{value!r} leaves its folder ('..')"
    return None


def _hex_id_problem(value: str) -> str | None:
    return None if is_task_id(value) else f"{value!r} is not a task id (64 lowercase hex digits)"


_COLUMN_TYPES: dict[str, dict[str, Any]] = {}


def _column_types(model: type[Any]) -> dict[str, Any]:
    """column → the Python type its ``Mapped[...]`` annotation declares (None among the union)."""
    found = _COLUMN_TYPES.get(model.__tablename__)
    if found is None:
        hints = typing.get_type_hints(model)
        found = _COLUMN_TYPES[model.__tablename__] = {
            name: typing.get_args(hint)[0] for name, hint in hints.items()
            if typing.get_origin(hint) is Mapped}
    return found


def _json_shape_problem(declared: Any, value: Any) -> str | None:
    """Whether a JSON column's value has the container type its annotation declares."""
    options = typing.get_args(declared) if isinstance(declared, types.UnionType) else (declared,)
    for option in options:
        if option is Any:
            return None
        origin = typing.get_origin(option) or option
        if origin in (dict, list) and isinstance(value, origin):
            args = typing.get_args(option)
            if origin is list and args == (str,) and not all(isinstance(v, str) for v in value):
                return "is a list with a non-string item; a list of strings is expected"
            return None
    want = " or ".join(getattr(typing.get_origin(o) or o, "__name__", str(o)) for o in options
                       if o is not type(None))
    return f"is a {type(value).__name__}; a {want} is expected"


def _text_problem(value: str) -> str | None:
    if "\x00" in value:
        return "contains a NUL character"
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        return "is not valid Unicode (a lone surrogate)"
    return None


def _value_problem(column: Any, declared: Any, value: Any) -> str | None:
    """Why ``value`` cannot go into ``column`` (None when it can)."""
    kind = column.type
    if value is None:
        return None if column.nullable else "is null; a value is required"
    if isinstance(kind, Boolean):
        return None if isinstance(value, bool) else \
            f"is a {type(value).__name__}; true or false is expected"
    if isinstance(kind, Integer):
        if not isinstance(value, int) or isinstance(value, bool):
            return f"is a {type(value).__name__}; an integer is expected"
        return None if -_INT64 <= value < _INT64 else f"{value} is out of range"
    if isinstance(kind, Float):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            return f"is a {type(value).__name__}; a number is expected"
        try:
            finite = math.isfinite(float(value))
        except OverflowError:
            finite = False
        return None if finite else f"{value!r} is not a finite number"
    if isinstance(kind, String):  # Text too
        if not isinstance(value, str):
            return f"is a {type(value).__name__}; a string is expected"
        if kind.length is not None and len(value) > kind.length:
            return f"is {len(value)} characters long; at most {kind.length} are allowed"
        return _text_problem(value)
    if isinstance(kind, JSON):
        return _json_shape_problem(declared, value)
    return f"has a column type ({kind}) an archive cannot restore"


def _check_row(path: Path, where: str, key: str, model: type[Any], row: Any) -> None:
    """One row: an object whose fields are the table's columns with values of their types."""
    if not isinstance(row, dict):
        raise _bad(path, where, None, f"is a {type(row).__name__}; a row (an object) is expected")
    columns = table(model).c
    unknown = sorted(str(k) for k in row if k not in columns)
    if unknown:
        raise _bad(path, where, unknown[0], f"is not a column of table {model.__tablename__}")
    declared = _column_types(model)
    dropped, needed = _DROPPED.get(key, set()), _NEEDED.get(key, set())
    auto = table(model).autoincrement_column
    for column in columns:
        name = column.key
        if name not in row:
            optional = column.nullable or column.default is not None or \
                column.server_default is not None or column is auto or name in dropped
            if name in needed or not optional:
                raise _bad(path, where, name, "is missing")
            continue
        problem = _value_problem(column, declared.get(name, Any), row[name])
        if problem is not None:
            raise _bad(path, where, name, problem)


def _unique_keys(key: str, model: type[Any]) -> list[tuple[str, ...]]:
    """The column tuples whose values must differ between rows once inserted."""
    tbl = table(model)
    keys = [tuple(c.key for c in tbl.primary_key.columns)]
    keys += [tuple(c.key for c in constraint.columns) for constraint in tbl.constraints
             if isinstance(constraint, UniqueConstraint)]
    dropped, replaced = _DROPPED.get(key, set()), _REPLACED.get(key, set())
    return [tuple(c for c in k if c not in replaced) for k in keys if not dropped & set(k)]


def _check_unique(path: Path, key: str, model: type[Any], rows: list[dict[str, Any]]) -> None:
    columns = table(model).c
    defaults = {c.key: getattr(c.default, "arg", None) for c in columns
                if c.default is not None and getattr(c.default, "is_scalar", False)}
    for names in _unique_keys(key, model):
        seen: dict[tuple[Any, ...], int] = {}
        for index, row in enumerate(rows):
            value = tuple(row.get(n, defaults.get(n)) for n in names)
            if value in seen:
                raise _bad(path, f"{key}[{index}]", ", ".join(names),
                           f"repeats the value of {key}[{seen[value]}]")
            seen[value] = index


@dataclass(frozen=True)
class ArchiveRules:
    """What an archive's rows must name, from the caller (the store package imports neither
    the task kinds nor the recipe): the registered task kinds, and why a name is no sweep name
    a recipe may give (None when it is one)."""

    kinds: frozenset[str]
    sweep_name_problem: Callable[[str], str | None]


def check_archive_rows(path: Path, rows: Any, rules: ArchiveRules) -> None:
    """Every row of an archive's rows document, as :func:`restore_archive` needs it.

    Types and required fields follow the store's tables; task ids are 64 lowercase hex
    digits, task kinds names in ``rules.kinds``, the sweep name one
    ``rules.sweep_name_problem`` accepts, artifact paths relative and below their folder; the links between
    rows (sweep and cell members, cells, task rows) point at rows of the archive, and no two
    rows share a key. A :class:`UsageError` names the archive, the row and the field.
    """
    if not isinstance(rows, dict) or rows.get("format") != ARCHIVE_FORMAT:
        raise _not_archive(path, f"no \"format\": \"{ARCHIVE_FORMAT}\"")
    if rows.get("version") != ARCHIVE_VERSION:
        raise UsageError(f"{path}: archive version {rows.get('version')!r}; this cotrainctl "
                         f"reads version {ARCHIVE_VERSION}")
    if _too_deep(rows, MAX_ROWS_DEPTH):
        raise _not_archive(path, f"its rows nest deeper than {MAX_ROWS_DEPTH} levels")
    for key in ("sweep", "sweep_tasks", *ARCHIVE_TABLES):
        if key not in rows:
            raise _bad(path, key, None, "is missing")
        want = dict if key == "sweep" else list
        if not isinstance(rows[key], want):
            raise _bad(path, key, None, f"is a {type(rows[key]).__name__}; a "
                                        f"{'row (an object)' if want is dict else 'list'} "
                                        "is expected")
    _check_row(path, "sweep", "sweeps", SweepModel, rows["sweep"])  # a name among them
    problem = rules.sweep_name_problem(rows["sweep"]["name"])
    if problem is not None:
        raise _bad(path, "sweep", "name", problem)
    for key, model in ARCHIVE_TABLES.items():
        first: set[str] | None = None
        for index, row in enumerate(rows[key]):
            _check_row(path, f"{key}[{index}]", key, model, row)
            if first is None:
                first = set(row)
            elif set(row) != first:  # one insert statement writes them all
                name = sorted(first ^ set(row))[0]
                raise _bad(path, f"{key}[{index}]", name,
                           f"is {'missing' if name in first else 'extra'}: the rows of a "
                           f"table have the same fields ({key}[0]'s)")
            for name in ("task_id", "input_id", *(("id",) if key == "tasks" else ())):
                if isinstance(row.get(name), str) and (problem := _hex_id_problem(row[name])):
                    raise _bad(path, f"{key}[{index}]", name, problem)
        _check_unique(path, key, model, rows[key])
    _check_links(path, rows, set(rules.kinds))


def _check_links(path: Path, rows: dict[str, Any], kinds: set[str]) -> None:
    """What the rows say beyond their types: kinds, states, paths, and the links between them."""
    ids: set[str] = set()
    for index, task in enumerate(rows["tasks"]):
        where = f"tasks[{index}]"
        if task["kind"] not in kinds or not _safe_name(task["kind"]):
            raise _bad(path, where, "kind", f"{task['kind']!r} is not a registered task kind "
                                            f"(known: {', '.join(sorted(kinds)) or 'none'})")
        if task.get("state", TaskState.PENDING) not in TaskState.ALL:
            raise _bad(path, where, "state", f"{task['state']!r} is not a task state "
                                             f"({', '.join(TaskState.ALL)})")
        ids.add(task["id"])
    seen: set[str] = set()
    for index, task_id in enumerate(rows["sweep_tasks"]):
        where = f"sweep_tasks[{index}]"
        if not isinstance(task_id, str):
            raise _bad(path, where, None, f"is a {type(task_id).__name__}; a task id is expected")
        if (problem := _hex_id_problem(task_id)) is not None:
            raise _bad(path, where, None, problem)
        if task_id in seen:
            raise _bad(path, where, None, f"task {task_id[:12]} is listed twice")
        seen.add(task_id)
    cells = {cell["id"] for cell in rows["cells"]}
    for key in ("sweep_tasks", "cell_tasks", *(m.__tablename__ for m in TASK_TABLES)):  # type: ignore[attr-defined]
        for index, row in enumerate(rows[key]):
            task_id = row if key == "sweep_tasks" else row["task_id"]
            if task_id not in ids:
                raise _bad(path, f"{key}[{index}]", None if key == "sweep_tasks" else "task_id",
                           f"task {task_id[:12]} is not among the archive's tasks")
            if key == "cell_tasks" and row["cell_id"] not in cells:
                raise _bad(path, f"{key}[{index}]", "cell_id",
                           f"cell {row['cell_id']} is not among the archive's cells")
    for index, row in enumerate(rows["artifacts"]):
        for name, problem in (("path", _relative_path_problem(row["path"])),
                              ("sha256", _hex_id_problem(row["sha256"]) and
                               f"{row['sha256']!r} is not a sha256 (64 lowercase hex digits)")):
            if problem:
                raise _bad(path, f"artifacts[{index}]", name, problem)


def read_archive_rows(path: Path, rules: ArchiveRules) -> dict[str, Any]:
    """The rows of an archive, every one checked (:func:`check_archive_rows`; a UsageError
    names what is wrong)."""
    try:
        with tarfile.open(path, "r") as tar:
            try:
                member = tar.getmember(ARCHIVE_ROWS)
            except KeyError:
                raise _not_archive(path, f"no {ARCHIVE_ROWS} in it") from None
            if not member.isfile():
                raise _not_archive(path, f"its {ARCHIVE_ROWS} is not a regular file")
            if member.size > MAX_ROWS_BYTES:
                raise _not_archive(path, f"its {ARCHIVE_ROWS} has {member.size} bytes; at most "
                                         f"{MAX_ROWS_BYTES} are read")
            handle = tar.extractfile(member)
            assert handle is not None  # a regular file
            payload = handle.read(MAX_ROWS_BYTES + 1)
        rows = json.loads(payload)
    except FileNotFoundError:
        raise UsageError(f"{path}: no such archive") from None
    except RecursionError:
        raise _not_archive(path, f"its {ARCHIVE_ROWS} nests too deep") from None
    except (*_ARCHIVE_ERRORS, ValueError, OSError) as exc:
        raise _not_archive(path, f"{exc.__class__.__name__}: {exc}") from None
    check_archive_rows(path, rows, rules)
    return rows


@dataclass
class RestoreSummary:
    name: str
    new_tasks: int
    existing_tasks: int
    files: int


def _inside(path: Path, target: Path, root: Path) -> Path:
    """``target``, once links are resolved a path strictly inside ``root`` (else UsageError)."""
    real_root, real = root.resolve(), target.resolve()
    if real_root not in real.parents:
        raise UsageError(f"{path}: {target} resolves to {real}, outside the store's folder "
                         f"{real_root}; nothing was restored")
    return target


def restore_archive(store: Store, path: Path, rules: ArchiveRules) -> RestoreSummary:
    """Load an archive into ``store``: the sweep (whose name must be free) and its tasks.

    Every row is checked first (:func:`read_archive_rows`), then every tar member
    (:func:`_unpack_new`), then every folder it would write (inside the store's folders).
    Tasks the store already has keep their rows and files; new tasks get their rows and their
    published files, which are unpacked into a staging folder and checked against their
    manifests and recorded checksums before anything is renamed into place or committed.
    """
    rows = read_archive_rows(path, rules)
    name = rows["sweep"]["name"]
    layout = store.layout
    ids = {t["id"] for t in rows["tasks"]}
    inputs = sorted({e["input_id"] for e in rows["edges"]} - ids)
    with store.session(readonly=True) as session:
        if session.scalar(select(SweepModel.id).where(SweepModel.name == name)) is not None:
            raise UsageError(f"{path}: the store already has a sweep named '{name}'; delete or "
                             "rename it first")
        known: set[str] = set()
        for part in chunks(sorted(ids)):
            known.update(session.scalars(select(TaskModel.id).where(TaskModel.id.in_(part))))
        found: set[str] = set()
        for part in chunks(inputs):
            found.update(session.scalars(select(TaskModel.id).where(TaskModel.id.in_(part))))
    for index, edge in enumerate(rows["edges"]):
        if edge["input_id"] not in ids | found:
            raise _bad(path, f"edges[{index}]", "input_id", f"task {edge['input_id'][:12]} is "
                                                            "neither in the archive nor the store")
    new = {t["id"]: t for t in rows["tasks"] if t["id"] not in known}
    targets = {task_id: _inside(path, layout.artifact_dir(t["kind"], task_id), layout.artifacts)
               for task_id, t in new.items()}
    layout.artifacts.mkdir(parents=True, exist_ok=True)  # staged beside: renames stay local
    staging = layout.artifacts / f"{RESTORE_PREFIX}{os.getpid()}.{time.time_ns()}"
    moved: list[Path] = []
    moved_logs: list[Path] = []
    try:
        files = _unpack_new(path, staging, {i: t["kind"] for i, t in new.items()},
                            set(rules.kinds))
        checksums: dict[str, dict[str, tuple[str, int]]] = {}
        for row in rows["artifacts"]:
            checksums.setdefault(row["task_id"], {})[row["path"]] = (row["sha256"], row["bytes"])
        for task in new.values():
            folder = staging / "artifacts" / task["kind"] / task["id"]
            _check_staged_manifest(path, task["id"], folder)
            if task["state"] == TaskState.SUCCEEDED:
                problems = verify_manifest(folder, checksums.get(task["id"], {}))
                if problems:
                    raise UsageError(f"{path}: task {task['id'][:12]} does not match its "
                                     f"checksums: {problems[0]}")
        with store.session() as session:
            insert_archive_rows(session, rows, set(new))
            for task_id, task in new.items():
                source = staging / "artifacts" / task["kind"] / task_id
                if source.is_dir():
                    target = _inside(path, targets[task_id], layout.artifacts)
                    target.parent.mkdir(parents=True, exist_ok=True)
                    if target.exists() or target.is_symlink():
                        remove_folder(_inside(path, target, layout.artifacts))
                    os.replace(source, target)
                    moved.append(target)
            logs = staging / "logs"
            if logs.is_dir():
                for log in sorted(logs.rglob("*.log")):
                    if not log.is_file() or log.is_symlink():
                        continue
                    target = _inside(path, layout.logs / log.relative_to(logs), layout.logs)
                    target.parent.mkdir(parents=True, exist_ok=True)
                    os.replace(log, target)
                    moved_logs.append(target)
    except BaseException:
        for target in moved:
            shutil.rmtree(target, ignore_errors=True)
        for target in moved_logs:
            target.unlink(missing_ok=True)
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return RestoreSummary(name, len(new), len(known), files)


def _check_staged_manifest(path: Path, task_id: str, folder: Path) -> None:
    """A staged task's manifest lists regular files below its folder, each with its size and
    sha256 (what ``verify_manifest``, ``gc`` and a later archive read; a UsageError if not)."""
    manifest_file = folder / MANIFEST_FILE
    if not manifest_file.is_file():
        return  # none: an unpublished task (a published one fails verify_manifest)
    where = f"task {task_id[:12]}'s {MANIFEST_FILE}"
    try:
        if manifest_file.stat().st_size > MAX_ROWS_BYTES:
            raise UsageError(f"{path}: {where} is larger than {MAX_ROWS_BYTES} bytes")
        manifest = json.loads(manifest_file.read_bytes())
    except (ValueError, RecursionError) as exc:
        raise UsageError(f"{path}: {where} is not JSON ({exc.__class__.__name__})") from None
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, dict) or _too_deep(manifest, MAX_ROWS_DEPTH):
        raise UsageError(f"{path}: {where} is not a manifest (no \"files\" object, or too deep)")
    for name, info in files.items():
        problem = _relative_path_problem(name)
        if problem is None and not (isinstance(info, dict) and isinstance(info.get("sha256"), str)
                                    and type(info.get("bytes")) is int):
            problem = f"{name!r} has no sha256 and bytes"
        if problem is None:
            listed = folder / name
            if (listed.exists() or listed.is_symlink()) and \
                    (listed.is_symlink() or not listed.is_file()):
                problem = f"{name!r} is not a regular file"
        if problem is not None:
            raise UsageError(f"{path}: {where}: file {problem}")


def _member_task(path: Path, member: tarfile.TarInfo, kinds: set[str]) -> tuple[str, str | None]:
    """(task id, kind or None for a log) of a tar member other than the rows, checked: a
    regular file under artifacts/<kind>/<id>/ or logs/<id[:2]>/<id>.<…> (else UsageError)."""
    name = member.name
    parts = tuple(name.split("/"))
    allowed = "only regular files under artifacts/<kind>/<task id>/ and logs/ are"
    if not member.isfile():
        raise UsageError(f"{path}: member '{name}' is not a regular file; {allowed}")
    if name.startswith("/") or "\\" in name or ".." in parts or "" in parts[:-1] or \
            PurePosixPath(name).is_absolute():
        raise UsageError(f"{path}: member '{name}' leaves the archive's folders; {allowed}")
    if parts[0] == "artifacts" and len(parts) > 3 and all(parts[3:]):
        kind, task_id = parts[1], parts[2]
        if kind not in kinds or not _safe_name(kind):
            raise UsageError(f"{path}: member '{name}': {kind!r} is not a registered task kind")
        if not is_task_id(task_id):
            raise UsageError(f"{path}: member '{name}': {task_id!r} is not a task id")
        return task_id, kind
    if parts[0] == "logs" and len(parts) == 3:
        task_id, dot, rest = parts[2].partition(".")
        if not is_task_id(task_id) or parts[1] != task_id[:2] or not dot or not _safe_name(rest):
            raise UsageError(f"{path}: member '{name}' is not logs/<id[:2]>/<task id>.<attempt>"
                             ".log")
        return task_id, None
    raise UsageError(f"{path}: unexpected member '{name}'; {allowed}")


def _unpack_new(path: Path, staging: Path, new: dict[str, str], kinds: set[str]) -> int:
    """Unpack the files of the new tasks (``new``: task id → kind) into ``staging``.

    Every member is checked before any is extracted (:func:`_member_task`): regular files
    under artifacts/<kind>/<id>/ (the kind the rows give the task) and logs/ only.
    """
    count = 0
    try:
        with tarfile.open(path, "r") as tar:
            wanted: list[tarfile.TarInfo] = []
            for member in tar.getmembers():
                if member.name == ARCHIVE_ROWS:
                    continue
                task_id, kind = _member_task(path, member, kinds)
                if task_id not in new:
                    continue
                if kind is not None and kind != new[task_id]:
                    raise UsageError(f"{path}: member '{member.name}': task {task_id[:12]} is "
                                     f"a {new[task_id]} task in the rows, not {kind}")
                wanted.append(member)
            for member in wanted:
                tar.extract(member, staging, filter="data")
                count += 1
    except _ARCHIVE_ERRORS as exc:
        raise _not_archive(path, f"{exc.__class__.__name__}: {exc}") from None
    except OSError as exc:
        if exc.errno is not None:  # writing the staging folder failed: not the archive's fault
            raise
        raise _not_archive(path, f"{exc.__class__.__name__}: {exc}") from None
    return count
