"""The start-up tuning's choices persist on disk, so a rerun on one machine uses the same kernels."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from torch import nn

from cotrainctl.policy import tuning


def _model() -> nn.Module:
    return nn.Sequential(tuning.TunedConv1d(64, 64, 3, padding=1))


def _run(model: nn.Module) -> dict[str, str]:
    x = torch.randn(4, 64, 8)  # small: timed only with min_work=0
    return tuning.tune(model, lambda: model(x), device=torch.device("cpu"), mode="measure",
                       min_work=0)


def test_choices_are_written_and_reused_without_measuring(fresh_tuning: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    first = _run(_model())
    saved = json.loads(fresh_tuning.read_text())
    assert len(saved) == 1 and list(saved.values()) == list(first.values())
    # a new process: nothing in memory; the disk says "gemm", whatever timing would say
    tuning.reset_caches()
    fresh_tuning.write_text(json.dumps({key: "gemm" for key in saved}))

    def no_timing(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise AssertionError("a cached shape was measured again")

    monkeypatch.setattr(tuning, "_time_options", no_timing)
    assert set(_run(_model()).values()) == {"gemm"}


def test_an_unreadable_or_unknown_choice_is_measured_again(fresh_tuning: Path) -> None:
    fresh_tuning.write_text("not json")
    assert set(_run(_model()).values()) <= {"native", "gemm"}
    saved = json.loads(fresh_tuning.read_text())  # rewritten whole
    fresh_tuning.write_text(json.dumps({key: "bogus" for key in saved}))
    tuning.reset_caches()
    assert set(_run(_model()).values()) <= {"native", "gemm"}


def test_an_empty_variable_turns_the_disk_cache_off(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(tuning.CACHE_ENV, "")
    assert tuning.cache_path() is None
