"""``sweep restore`` of crafted archives: a UsageError, and nothing outside the store touched.

A real archive of the lifecycle tests' sweep ``tiny`` (their ``built`` store, archived with
:func:`write_archive`) is altered: rows whose kind, id or path leave the store, rows of the
wrong types, tar members that are links, devices or escape their folder, files that are no
tar at all. Every restore either raises :class:`UsageError` or succeeds; a folder next to the
store (``outside/victim``) keeps its bytes, and a refused restore leaves the store's database
and files as they were. A crafted archive is the real one with a new ``sweep.json`` (or other
members) appended: the last member of a name wins.
"""

from __future__ import annotations

import copy
import gzip
import hashlib
import io
import json
import shutil
import tarfile
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from cotrainctl.errors import UsageError
from cotrainctl.recipe.checks import sweep_name_problem
from cotrainctl.store import archive as lifecycle_archive
from cotrainctl.store.archive import (
    ARCHIVE_ROWS,
    ArchiveRules,
    read_archive_rows,
    restore_archive,
    write_archive,
)
from cotrainctl.store.db import Store
from cotrainctl.tasks.registry import known_kinds
from tests.store.test_lifecycle import built, snapshot  # noqa: F401  (built: the fixture)

RULES = ArchiveRules(frozenset(known_kinds()), sweep_name_problem)


# -- the real archive and an empty store to restore into -----------------------------------------
@pytest.fixture(scope="module")
def archive(built: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:  # noqa: F811
    root = tmp_path_factory.mktemp("hostile")
    source = root / "source"
    shutil.copytree(built, source)
    db = Store.open(source)
    try:
        write_archive(db, "tiny", root / "tiny.tar")
    finally:
        db.dispose()
    return root / "tiny.tar"


@pytest.fixture(scope="module")
def original(archive: Path) -> dict[str, Any]:
    return read_archive_rows(archive, RULES)


@pytest.fixture(scope="module")
def empty_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("empty") / "store"
    Store.open(folder).dispose()
    return folder


def digest(root: Path) -> dict[str, str]:
    """Every entry under ``root``: a link's target, a file's sha256, or 'dir'."""
    out = {".": "dir" if root.is_dir() else "missing"}
    for p in sorted(root.rglob("*")):
        out[str(p.relative_to(root))] = (f"-> {p.readlink()}" if p.is_symlink() else
                                         hashlib.sha256(p.read_bytes()).hexdigest()
                                         if p.is_file() else "dir")
    return out


def database(store: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(store.glob("cotrain.db*"))}


class Place:
    """A store copied from ``empty_store`` and a victim folder beside it."""

    def __init__(self, root: Path, empty_store: Path) -> None:
        self.root = root
        self.store = root / "store"
        shutil.copytree(empty_store, self.store)
        self.outside = root / "outside"
        (self.outside / "victim").mkdir(parents=True)
        (self.outside / "victim" / "data").write_bytes(b"must survive")
        (self.outside / ("e" * 64)).mkdir()
        (self.outside / ("e" * 64) / "MANIFEST.json").write_text('{"files": {}}')
        self.before = digest(self.outside)
        self.db_before = database(self.store)
        self.files_before = snapshot(self.store)

    def restore(self, path: Path) -> lifecycle_archive.RestoreSummary:
        db = Store.open(self.store)
        try:
            return restore_archive(db, path, RULES)
        finally:
            db.dispose()

    def refused(self, path: Path, *fragments: str) -> str:
        """Restore ``path``, expecting a UsageError naming ``fragments``; nothing changed."""
        with pytest.raises(UsageError) as caught:
            self.restore(path)
        message = str(caught.value)
        assert str(path) in message
        for fragment in fragments:
            assert fragment in message, message
        self.unchanged()
        return message

    def unchanged(self) -> None:
        assert digest(self.outside) == self.before
        assert database(self.store) == self.db_before
        assert snapshot(self.store) == self.files_before
        assert not list((self.store / "artifacts").glob(".restore.*"))


@pytest.fixture
def place(tmp_path: Path, empty_store: Path) -> Place:
    return Place(tmp_path / "place", empty_store)


def craft(archive: Path, dest: Path, rows: Any = None,
          members: tuple[tuple[tarfile.TarInfo, bytes | None], ...] = ()) -> Path:
    """The real archive with ``rows`` as its new rows member and ``members`` appended."""
    shutil.copyfile(archive, dest)
    with tarfile.open(dest, "a") as tar:
        for info, payload in members:
            tar.addfile(info, io.BytesIO(payload) if payload is not None else None)
        if rows is not None:
            payload = rows if isinstance(rows, bytes) else json.dumps(rows).encode()
            info = tarfile.TarInfo(ARCHIVE_ROWS)
            info.size = len(payload)
            tar.addfile(info, io.BytesIO(payload))
    return dest


def member(name: str, kind: bytes = tarfile.REGTYPE, payload: bytes = b"x",
           link: str = "") -> tuple[tarfile.TarInfo, bytes | None]:
    info = tarfile.TarInfo(name)
    info.type, info.linkname = kind, link
    if kind == tarfile.REGTYPE:
        info.size = len(payload)
        return info, payload
    return info, None


def task_of(rows: dict[str, Any], kind: str) -> tuple[int, dict[str, Any]]:
    return next((i, t) for i, t in enumerate(rows["tasks"]) if t["kind"] == kind)


# -- a real archive restores -----------------------------------------------------------------------
def test_the_real_archive_restores(archive: Path, original: dict[str, Any],
                                   place: Place) -> None:
    summary = place.restore(archive)
    assert (summary.name, summary.new_tasks, summary.existing_tasks) == ("tiny", 8, 0)
    for task in original["tasks"]:
        assert (place.store / "artifacts" / task["kind"] / task["id"] / "MANIFEST.json").is_file()
    assert digest(place.outside) == place.before


# -- crafted rows ----------------------------------------------------------------------------------
Mutation = Callable[[dict[str, Any], Place], tuple[str, ...]]
DELETE = object()  # _task(...=DELETE): remove the field


def _task(which: str, /, **values: Any) -> Mutation:
    def mutate(rows: dict[str, Any], place: Place) -> tuple[str, ...]:
        index, task = task_of(rows, which)
        for name, value in values.items():
            value = value(place) if callable(value) else value
            if value is DELETE:
                del task[name]
            else:
                task[name] = value
        return (f"tasks[{index}]",)
    return mutate


def _set(key: str, index: int | None, name: str | None, value: Any) -> Mutation:
    def mutate(rows: dict[str, Any], place: Place) -> tuple[str, ...]:
        if index is None and name is not None:
            rows[key][name] = value
        elif index is None:
            rows[key] = value
        elif name is None:
            rows[key][index] = value
        else:
            rows[key][index][name] = value
        return (key,)
    return mutate


CRAFTED: dict[str, tuple[Mutation, str]] = {
    # the issue's archive: deletes outside/victim with the old restore
    "kind absolute": (_task("eval", kind=lambda p: str(p.outside), id="victim",
                            state="failed"), "field 'kind'"),
    "kind /tmp/x": (_task("eval", kind="/tmp/x"), "field 'kind'"),
    "kind ../../x": (_task("eval", kind="../../../outside"), "field 'kind'"),
    "kind unknown": (_task("eval", kind="nokind"), "is not a registered task kind"),
    "kind number": (_task("eval", kind=7), "field 'kind'"),
    "kind missing": (_task("eval", kind=DELETE), "field 'kind': is missing"),
    "id ../x": (_task("eval", id="../x"), "field 'id'"),
    "id victim": (_task("eval", id="victim", state="failed"), "field 'id'"),
    "id upper hex": (_task("eval", id="E" * 64), "is not a task id"),
    "id non-hex": (_task("eval", id="g" * 64), "is not a task id"),
    "id too long": (_task("eval", id="e" * 65), "field 'id'"),
    "id number": (_task("eval", id=12), "field 'id'"),
    "state unknown": (_task("eval", state="done"), "field 'state'"),
    "params a list": (_task("eval", params=[1, 2]), "field 'params'"),
    "created_at a string": (_task("eval", created_at="yesterday"), "field 'created_at'"),
    "created_at NaN": (_task("eval", created_at=float("nan")), "not a finite number"),
    "version a bool": (_task("eval", version=True), "field 'version'"),
    "attempts too big": (_task("eval", attempts=2 ** 70), "out of range"),
    "label NUL": (_task("eval", label="a\x00b"), "NUL"),
    "label surrogate": (_task("eval", label="\ud800"), "Unicode"),
    "unknown column": (_task("eval", owner="me"), "field 'owner'"),
    "task row a list": (_set("tasks", 0, None, ["id", "kind"]), "tasks[0]: is a list"),
    "tasks an object": (_set("tasks", None, None, {"a": 1}), "tasks: is a dict"),
    "tasks missing": (lambda rows, place: (rows.pop("tasks"), ())[1], "tasks: is missing"),
    "sweep a list": (_set("sweep", None, None, []), "sweep: is a list"),
    "sweep name ../x": (_set("sweep", None, "name", "../x"), "field 'name'"),
    "sweep name absolute": (_set("sweep", None, "name", "/tmp/x"), "is not a sweep name"),
    "sweep name number": (_set("sweep", None, "name", 3), "field 'name'"),
    "sweep tags of numbers": (_set("sweep", None, "tags", [1]), "field 'tags'"),
    "sweep_tasks item a number": (_set("sweep_tasks", 0, None, 5), "sweep_tasks[0]"),
    "sweep_tasks item ../x": (_set("sweep_tasks", 0, None, "../x"), "sweep_tasks[0]"),
    "sweep_tasks unknown task": (_set("sweep_tasks", 0, None, "f" * 64),
                                 "not among the archive's tasks"),
    "artifact path ../../etc": (_set("artifacts", 0, "path", "../../etc"), "field 'path'"),
    "artifact path absolute": (_set("artifacts", 0, "path", "/etc/passwd"), "field 'path'"),
    "artifact task_id ../x": (_set("artifacts", 0, "task_id", "../x"), "field 'task_id'"),
    "artifact bytes a string": (_set("artifacts", 0, "bytes", "9"), "field 'bytes'"),
    "artifact sha256 not hex": (_set("artifacts", 0, "sha256", "z" * 64), "field 'sha256'"),
    "cell_tasks unknown cell": (_set("cell_tasks", 0, "cell_id", 10 ** 6), "field 'cell_id'"),
    "edge input ../x": (_set("edges", 0, "input_id", "../x"), "field 'input_id'"),
    "edge input unknown": (_set("edges", 0, "input_id", "d" * 64), "nor the store"),
    "duplicate task": (lambda rows, place: (rows["tasks"].append(rows["tasks"][0]), ())[1],
                       "repeats the value"),
}
#: refused by what the store holds, not by the archive alone
STORE_CHECKED = {"edge input unknown"}


@pytest.mark.parametrize("case", sorted(CRAFTED))
def test_crafted_rows_are_refused(case: str, archive: Path, original: dict[str, Any],
                                  place: Place) -> None:
    mutate, fragment = CRAFTED[case]
    rows = copy.deepcopy(original)
    mutate(rows, place)
    crafted = craft(archive, place.root / "crafted.tar", rows)
    place.refused(crafted, fragment)
    if case not in STORE_CHECKED:
        with pytest.raises(UsageError):  # what the CLI runs before it opens the store
            read_archive_rows(crafted, RULES)


def test_a_member_of_another_kind_is_refused(archive: Path, original: dict[str, Any],
                                             place: Place) -> None:
    rows = copy.deepcopy(original)
    _, train = task_of(rows, "train")
    train["kind"] = "eval"  # the rows say eval; its files are under artifacts/train/
    place.refused(craft(archive, place.root / "kind.tar", rows), "not train")


def _renamed(rows: dict[str, Any], old: str, new: str) -> dict[str, Any]:
    """``rows`` with task id ``old`` replaced by ``new`` in every row that names it."""
    return json.loads(json.dumps(rows).replace(json.dumps(old), json.dumps(new)))


@pytest.mark.parametrize("kind, task_id", [
    ("{outside}", "victim"),  # the issue's: the old restore removed outside/victim
    ("eval", "../../../../../outside/victim"),  # the old restore moved it away
])
def test_the_issues_archives_touch_nothing_outside(kind: str, task_id: str, archive: Path,
                                                   original: dict[str, Any],
                                                   place: Place) -> None:
    _, task = task_of(original, "eval")
    rows = _renamed(original, task["id"], task_id)
    _, evil = task_of(rows, "eval")
    evil["kind"], evil["state"] = kind.format(outside=place.outside), "failed"
    place.refused(craft(archive, place.root / "issue.tar", rows), "tasks[", "field '")
    assert (place.outside / "victim" / "data").read_bytes() == b"must survive"


# -- crafted members -------------------------------------------------------------------------------
def _members(original: dict[str, Any], place: Place) -> dict[str, tuple[Any, ...]]:
    _, train = task_of(original, "train")
    folder = f"artifacts/train/{train['id']}"
    victim = place.outside / "victim" / "data"
    return {
        "symlink": (member(f"{folder}/evil", tarfile.SYMTYPE, link=str(victim)),),
        "hardlink": (member(f"{folder}/evil", tarfile.LNKTYPE, link=str(victim)),),
        "device": (member(f"{folder}/evil", tarfile.CHRTYPE),),
        "fifo": (member(f"{folder}/evil", tarfile.FIFOTYPE),),
        "directory": (member(f"{folder}/sub", tarfile.DIRTYPE),),
        "dot-dot": (member(f"{folder}/../../../../outside/victim/data"),),
        "absolute": (member(str(victim)),),
        "kind ..": (member(f"artifacts/../{train['id']}/x"),),
        "kind unknown": (member(f"artifacts/nokind/{train['id']}/x"),),
        "id not hex": (member("artifacts/train/victim/x"),),
        "outside artifacts/ and logs/": (member("work/x"),),
        "log of another prefix": (member(f"logs/zz/{train['id']}.1.log"),),
        "log not a task's": (member("logs/ab/notatask.log"),),
    }


MEMBER_CASES = ["symlink", "hardlink", "device", "fifo", "directory", "dot-dot", "absolute",
                "kind ..", "kind unknown", "id not hex", "outside artifacts/ and logs/",
                "log of another prefix", "log not a task's"]


@pytest.mark.parametrize("case", MEMBER_CASES)
def test_crafted_members_are_refused_before_extraction(case: str, archive: Path,
                                                       original: dict[str, Any],
                                                       place: Place) -> None:
    crafted = craft(archive, place.root / "member.tar", members=_members(original, place)[case])
    place.refused(crafted, "member")


def test_a_manifest_listing_files_outside_is_refused(archive: Path, original: dict[str, Any],
                                                     place: Place, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    _, train = task_of(original, "train")
    manifest = json.dumps({"files": {"../../../../outside/victim/data": {
        "sha256": hashlib.sha256(b"must survive").hexdigest(), "bytes": 12}}}).encode()
    crafted = craft(archive, place.root / "manifest.tar", members=(
        member(f"artifacts/train/{train['id']}/MANIFEST.json", payload=manifest),))
    read: list[Path] = []
    checksum = lifecycle_archive.verify_manifest

    def spy(folder: Path, expected: Any = None) -> list[str]:
        read.append(folder)
        return checksum(folder, expected)
    monkeypatch.setattr(lifecycle_archive, "verify_manifest", spy)
    place.refused(crafted, "MANIFEST.json", "leaves its folder")
    assert all(f.name != train["id"] for f in read)  # never checked against the outside file


def test_a_store_folder_linked_outside_is_never_written(archive: Path, place: Place) -> None:
    """artifacts/eval is a link to the victim's folder: refused, nothing there removed."""
    (place.store / "artifacts").mkdir(exist_ok=True)
    (place.store / "artifacts" / "eval").symlink_to(place.outside, target_is_directory=True)
    place.files_before = snapshot(place.store)
    place.refused(archive, "outside the store's folder")


# -- files that are no archive ---------------------------------------------------------------------
def _gzip_truncated(archive: Path, dest: Path) -> None:
    data = gzip.compress(archive.read_bytes(), compresslevel=1)
    dest.write_bytes(data[: len(data) // 2])


def _tar_of(dest: Path, *entries: tuple[tarfile.TarInfo, bytes | None]) -> None:
    with tarfile.open(dest, "w") as tar:
        for info, payload in entries:
            tar.addfile(info, io.BytesIO(payload) if payload is not None else None)


BROKEN: dict[str, Callable[[Path, Path], object]] = {
    "random bytes": lambda a, d: d.write_bytes(bytes(range(256)) * 8),
    "empty file": lambda a, d: d.write_bytes(b""),
    "truncated in the rows": lambda a, d: d.write_bytes(a.read_bytes()[:700]),
    "truncated in the files": lambda a, d: d.write_bytes(
        a.read_bytes()[: a.stat().st_size * 2 // 3]),
    "gzip truncated": _gzip_truncated,
    "no rows member": lambda a, d: _tar_of(d, member("logs/readme")),
    "rows a directory": lambda a, d: _tar_of(d, member(ARCHIVE_ROWS, tarfile.DIRTYPE)),
    "rows a symlink": lambda a, d: _tar_of(d, member(ARCHIVE_ROWS, tarfile.SYMTYPE,
                                                     link="/etc/passwd")),
    "rows not JSON": lambda a, d: _tar_of(d, member(ARCHIVE_ROWS, payload=b"{not json")),
    "rows not UTF-8": lambda a, d: _tar_of(d, member(ARCHIVE_ROWS, payload=b'"\xff\xfe"x')),
    "rows nested 100000 deep": lambda a, d: _tar_of(d, member(
        ARCHIVE_ROWS, payload=b"[" * 100_000 + b"]" * 100_000)),
    "rows a list": lambda a, d: _tar_of(d, member(ARCHIVE_ROWS, payload=b"[1, 2]")),
    "a directory": lambda a, d: d.mkdir(),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_files_are_refused(case: str, archive: Path, place: Place) -> None:
    broken = place.root / "broken.tar"
    BROKEN[case](archive, broken)
    message = place.refused(broken)
    assert "Traceback" not in message


def test_rows_nested_deep_inside_a_row(archive: Path, original: dict[str, Any],
                                       place: Place) -> None:
    rows = copy.deepcopy(original)
    nested: Any = 1
    for _ in range(500):  # json.loads reads it; the store would not write it back
        nested = {"a": nested}
    rows["tasks"][0]["params"] = nested
    place.refused(craft(archive, place.root / "deep.tar", rows), "deeper than")


def test_huge_rows_are_not_read(archive: Path, original: dict[str, Any], place: Place,
                                monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setattr(lifecycle_archive, "MAX_ROWS_BYTES", 1000)
    place.refused(archive, "at most 1000 are read")


# -- any mutation of the rows ----------------------------------------------------------------------
HOSTILE = st.sampled_from([
    "/tmp/x", "../../x", "../../../outside", "..", ".", "", "victim", "x/../../y", "a" * 65,
    "E" * 64, "e" * 64, "0" * 63, "train", "eval", "tiny", "\x00", "\ud800", None, 0, -1,
    2 ** 64, 1.5, float("nan"), float("inf"), True, [], {}, [1], {"a": 1}, ["x"],
])
VALUES = st.one_of(HOSTILE, st.text(max_size=6), st.integers(), st.floats(),
                   st.lists(st.integers(), max_size=2))
TABLES = ["sweep", "sweep_tasks", "cells", "cell_tasks", "tasks", "edges", "attempts",
          "metrics", "trials", "records", "artifacts"]


def _mutate(rows: dict[str, Any], data: st.DataObject, outside: Path) -> None:
    key = data.draw(st.sampled_from(TABLES))
    value = data.draw(st.one_of(VALUES, st.just(str(outside)), st.just(str(outside / "victim"))))
    action = data.draw(st.sampled_from(["set", "set", "set", "delete", "add", "row", "table",
                                        "duplicate"]))
    container = rows[key]
    if action == "table":
        rows[key] = value
        return
    if isinstance(container, list):
        if not container:
            return
        index = data.draw(st.integers(0, len(container) - 1))
        if action == "duplicate":
            container.append(copy.deepcopy(container[index]))
            return
        if action == "row" or not isinstance(container[index], dict):
            container[index] = value
            return
        container = container[index]
    if not isinstance(container, dict) or not container:
        return
    name = data.draw(st.sampled_from(sorted(container)))
    if action == "delete":
        del container[name]
    elif action == "add":
        container[name + "_x"] = value
    else:
        container[name] = value


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_any_mutation_is_refused_or_restored_inside_the_store(
        data: st.DataObject, archive: Path, original: dict[str, Any], empty_store: Path,
        tmp_path: Path) -> None:
    place = Place(Path(tempfile.mkdtemp(dir=tmp_path)), empty_store)
    rows = copy.deepcopy(original)
    for _ in range(data.draw(st.integers(1, 3))):
        _mutate(rows, data, place.outside)
    crafted = craft(archive, place.root / "mutated.tar", json.dumps(rows).encode())
    try:
        place.restore(crafted)
    except UsageError as exc:
        event("refused")
        assert str(crafted) in str(exc)
        place.unchanged()
    else:
        event("restored")
        assert digest(place.outside) == place.before
        assert not [p for p in place.store.rglob("*") if p.is_symlink()]
    shutil.rmtree(place.root)
