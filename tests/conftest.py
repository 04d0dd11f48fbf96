"""Shared fixtures: the test-only task kinds and a store in a temporary folder."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ.setdefault("COTRAINCTL_PLUGINS", "cotrainctl.testing.kinds")
# kernel choices of the trainers' start-up tuning: one cache per test run, not the user's
os.environ.setdefault("COTRAINCTL_TUNING_CACHE",
                      os.path.join(tempfile.mkdtemp(prefix="cotrainctl-tuning-"), "tuning.json"))
import cotrainctl.testing.kinds  # noqa: E402,F401  (registers noop/steps/fsteps in this process too)


@pytest.fixture
def fresh_tuning(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[Path]:
    """An empty kernel-tuning cache on disk and in memory and the default tuning mode, as on a
    new machine; the choices made during the test are forgotten after it."""
    from cotrainctl.policy import tuning

    path = tmp_path / "tuning.json"
    monkeypatch.setenv(tuning.CACHE_ENV, str(path))
    monkeypatch.delenv(tuning.MODE_ENV, raising=False)
    tuning.reset_caches()
    yield path
    tuning.reset_caches()


@pytest.fixture
def store_dir(tmp_path: Path) -> Path:
    return tmp_path / "store"


@pytest.fixture
def store(store_dir: Path) -> Iterator[object]:
    from cotrainctl.store.db import Store

    db = Store.open(store_dir)
    yield db
    db.dispose()
