"""The store conformance suite on PostgreSQL (``-m postgres``; ``.ci/run`` starts a server).

The server comes from ``COTRAINCTL_TEST_POSTGRES_URL`` (a ``postgresql+psycopg://`` URL of a
database the user may create databases from); every store gets a database of its own, dropped
afterwards. ``.ci/postgres/start.sh`` starts a private server and prints the variable.
"""

from __future__ import annotations

import itertools
import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from cotrainctl.testing.conformance.store import CHECKS, StoreFactory, StoreTarget

pytestmark = pytest.mark.postgres

SERVER_URL = os.environ.get("COTRAINCTL_TEST_POSTGRES_URL", "")


@pytest.fixture
def postgres_factory(tmp_path: Path) -> Iterator[StoreFactory]:
    """Fresh PostgreSQL stores, each in a new database, with their files under ``tmp_path``."""
    if not SERVER_URL:
        pytest.skip("COTRAINCTL_TEST_POSTGRES_URL is not set (start a server with "
                    ".ci/postgres/start.sh)")
    pytest.importorskip("psycopg", reason="the postgres extra is not installed "
                                          "(pip install 'cotrainctl[postgres]')")
    admin = create_engine(SERVER_URL, isolation_level="AUTOCOMMIT")
    created: list[str] = []
    counter = itertools.count()

    def make() -> StoreTarget:
        name = f"cotrainctl_test_{uuid.uuid4().hex[:12]}"
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        created.append(name)
        url = make_url(SERVER_URL).set(database=name).render_as_string(hide_password=False)
        files = tmp_path / f"files{next(counter)}"
        return StoreTarget(url, files, files, needs_artifacts=True)

    try:
        yield make
    finally:
        with admin.connect() as conn:
            for name in created:
                conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__)
def test_postgres_store_conformance(check, postgres_factory: StoreFactory) -> None:  # type: ignore[no-untyped-def]
    check(postgres_factory)
