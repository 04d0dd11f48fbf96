"""``cotrainctl tune`` measures a recipe's policies once and writes the tuning cache, from which
a training then takes its kernels without timing anything."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from cotrainctl.policy import tuning
from cotrainctl.testing.cli import run_cli as cli

RECIPE = """\
name: tuned
policy: {preset: tiny, observations: state, down_dims: [32, 64, 128]}
train: {steps: 4, batch_size: 64, device: cpu}
datasets:
  target: {demos: 2, shard_size: 2}
sweep:
  alpha: [1]
"""


def test_tune_writes_the_cache_a_training_then_reads(fresh_tuning: Path, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                     monkeypatch, capsys) -> None:
    recipe = tmp_path / "tuned.yaml"
    recipe.write_text(RECIPE)
    code, out, _ = cli(monkeypatch, capsys, "tune", "--recipe", str(recipe))
    assert code == 0, out
    assert "tiny state U-Net 32/64/128, batch 64, 1 thread" in out
    saved = json.loads(fresh_tuning.read_text())
    assert f"{len(saved)} measured choices written to {fresh_tuning}" in out
    assert saved and set(saved.values()) <= {"native", "gemm"}
    # every entry is for the thread count the training task asks for (one: a state policy)
    assert all(", 1, 'cpu', True)" in json.loads(key)[0] for key in saved)
    # a training's start on this machine: every shape from the fresh_tuning or guessed, none timed
    from cotrainctl.policy.config import PolicyConfig
    from cotrainctl.policy.model import DiffusionPolicy
    from cotrainctl.tasks.tuning_targets import shape_only_normalizer

    def never(*args: object, **kwargs: object) -> dict[str, float]:
        raise AssertionError("a shape was timed again")

    tuning.reset_caches()
    monkeypatch.setattr(tuning, "_time_options", never)
    config = PolicyConfig.from_preset("tiny", observations="state", down_dims=(32, 64, 128))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        chosen = DiffusionPolicy(config, shape_only_normalizer(config)).tune(64)
    finally:
        torch.set_num_threads(threads)
    assert len(chosen) == 33


def test_tune_refuses_an_empty_cache_variable_and_bad_options(monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv(tuning.CACHE_ENV, "")
    code, _, err = cli(monkeypatch, capsys, "tune", "--preset", "tiny")
    assert code == 2 and "COTRAINCTL_TUNING_CACHE is empty" in err
    monkeypatch.setenv(tuning.CACHE_ENV, "/tmp/never-written.json")
    code, _, err = cli(monkeypatch, capsys, "tune", "--preset", "huge")
    assert code == 2 and "--preset must be one of tiny, small, paper; got 'huge'" in err
