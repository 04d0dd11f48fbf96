"""Finding tasks by id prefix: fault 18, ``_`` and ``%`` are not wildcards."""

from __future__ import annotations

import time

import pytest

from cotrainctl.errors import UsageError
from cotrainctl.store.db import Store
from cotrainctl.store.models import TaskModel
from cotrainctl.store.queries import find_task


def _add(store: Store, *ids: str) -> None:
    now = time.time()
    with store.session() as session:
        for task_id in ids:
            session.add(TaskModel(id=task_id, kind="noop", version=1, params={}, label=task_id,
                                  state="pending", created_at=now, updated_at=now))


def test_prefix_wildcards_match_literally(store: Store) -> None:
    _add(store, "abc_def0001", "abcXdef0002", "abc%de0003", "abcZZZZ0004")
    with store.session(readonly=True) as session:
        assert find_task(session, "abc_def").id == "abc_def0001"  # not also abcXdef…
        assert find_task(session, "abc%de").id == "abc%de0003"  # not every abc…
        with pytest.raises(UsageError, match="no task with id starting 'ab%ZZZ'"):
            find_task(session, "ab%ZZZ")
        with pytest.raises(UsageError, match="no task with id starting '______'"):
            find_task(session, "______")


def test_unique_prefix_and_ambiguity(store: Store) -> None:
    _add(store, "ffee000001", "ffee000002")
    with store.session(readonly=True) as session:
        assert find_task(session, "ffee000001").id == "ffee000001"
        with pytest.raises(UsageError, match="ambiguous"):
            find_task(session, "ffee00")
