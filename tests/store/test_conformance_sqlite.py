"""The store conformance suite on SQLite: a folder store, and a ``sqlite:///`` URL store."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from cotrainctl.testing.conformance.store import CHECKS, StoreFactory, StoreTarget


@pytest.fixture(params=["folder", "url"])
def sqlite_factory(request: pytest.FixtureRequest, tmp_path: Path) -> StoreFactory:
    """Fresh SQLite stores: ``--store DIR``, or a file URL whose files go to ``--artifacts``."""
    counter = itertools.count()

    def make() -> StoreTarget:
        folder = tmp_path / f"s{next(counter)}"
        if request.param == "folder":
            return StoreTarget(str(folder / "store"), None, folder / "store")
        # a file URL (not a folder store): its files live wherever --artifacts says
        return StoreTarget(f"sqlite:///{folder / 'db' / 'cotrain.db'}", folder / "files",
                           folder / "files")

    return make


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__)
def test_sqlite_store_conformance(check, sqlite_factory: StoreFactory) -> None:  # type: ignore[no-untyped-def]
    check(sqlite_factory)


def test_sqlite_file_url_without_artifacts_keeps_files_beside_the_database(tmp_path: Path,
                                                                           ) -> None:
    from cotrainctl.store.db import ARTIFACTS_SETTING, Store
    from cotrainctl.store.models import SettingModel

    url = f"sqlite:///{tmp_path / 'db' / 'cotrain.db'}"
    store = Store.open(url)
    try:
        assert store.layout.root == (tmp_path / "db").resolve()
        with store.session(readonly=True) as session:
            recorded = session.get(SettingModel, ARTIFACTS_SETTING)
        assert recorded is not None and recorded.value == str((tmp_path / "db").resolve())
    finally:
        store.dispose()
    with pytest.raises(Exception, match="recorded in the store"):
        Store.open(url, artifacts=tmp_path / "other")


def _cli(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
         *args: str) -> tuple[int, str]:
    import sys

    from cotrainctl.cli import app as app_module

    monkeypatch.setattr(sys, "argv", ["cotrainctl", *args])
    code = app_module.handle_errors(app_module.build_app())
    return code, capsys.readouterr().err


def test_cli_refuses_a_url_store_without_a_folder(monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str],
                                                  tmp_path: Path) -> None:
    monkeypatch.chdir(tmp_path)
    code, err = _cli(monkeypatch, capsys, "status", "--store", "sqlite://")
    assert code == 2 and "Traceback" not in err
    assert "<command line>: --store sqlite://" in err and "--artifacts DIR" in err
    assert list(tmp_path.iterdir()) == []  # no ./store guessed


def test_cli_refuses_artifacts_beside_a_folder_store(monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str],
                                                     tmp_path: Path) -> None:
    store, other = tmp_path / "store", tmp_path / "other"
    code, err = _cli(monkeypatch, capsys, "status", "--store", str(store), "--artifacts",
                     str(other))
    assert code == 2 and "Traceback" not in err
    assert f"--artifacts {other}" in err and str(store.resolve()) in err
    assert not store.exists() and not other.exists()
    code, _ = _cli(monkeypatch, capsys, "store", "init", "--store", str(store), "--artifacts",
                   str(store))
    assert code == 0 and (store / "cotrain.db").is_file()
