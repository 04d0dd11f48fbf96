"""A worker runs many tasks: each gets the threads it asked for, not the first task's."""

from __future__ import annotations

import os

import torch

from cotrainctl.tasks.execute import _limit_threads


def test_each_task_sets_its_own_thread_count(monkeypatch) -> None:
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.delenv(var, raising=False)
    before = torch.get_num_threads()
    try:
        _limit_threads(1)  # a datagen task
        assert os.environ["OMP_NUM_THREADS"] == "1" and torch.get_num_threads() == 1
        _limit_threads(2)  # then a training task in the same worker
        assert os.environ["OMP_NUM_THREADS"] == "2" and torch.get_num_threads() == 2
        assert os.environ["MKL_NUM_THREADS"] == os.environ["OPENBLAS_NUM_THREADS"] == "2"
    finally:
        torch.set_num_threads(before)
