"""A checkpoint records the kernels its weights computed with, and a loaded policy applies them,
whatever the tuning caches of the machine that loads it say."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from cotrainctl.data.normalizer import Normalizer
from cotrainctl.policy import tuning
from cotrainctl.policy.model import NORMALIZED_FIELDS, DiffusionPolicy
from cotrainctl.train.checkpoint import POLICY_TUNING, CheckpointError, load_policy
from cotrainctl.train.config import TrainerConfig
from cotrainctl.train.trainer import Trainer

CAMERAS = ["state", "target", "overhead_camera", "wrist_camera"]


def _config() -> TrainerConfig:
    return TrainerConfig(steps=2, batch_size=4, lr=1e-3, alpha=0.5, warmup_steps=1,
                         checkpoints=1, save_every=1000, log_every=1, test_samples=4,
                         device="cpu", tune=True)


def _alternative(layer: tuning.Tunable, shape: tuple[int, ...]) -> str:
    return layer.options[-1]


@pytest.fixture
def trained(tmp_path: Path, micro_config, train_data, fresh_tuning: Path,  # type: ignore[no-untyped-def]
            monkeypatch: pytest.MonkeyPatch) -> Trainer:
    """A trainer whose tuning chose every layer's alternative (X: NCHW stages, gemm convs)."""
    monkeypatch.setenv(tuning.MODE_ENV, "defaults")
    monkeypatch.setattr(tuning.TunedConv1d, "guess", _alternative)
    monkeypatch.setattr(tuning.MemoryFormatted, "guess", _alternative)
    trainer = Trainer(micro_config(), _config(), train_data, tmp_path / "run")
    trainer.run()
    monkeypatch.undo()  # the guesses and the cache's environment as they were
    return trainer


def test_a_loaded_policy_runs_the_recorded_kernels_not_the_caches(  # type: ignore[no-untyped-def]
        trained: Trainer, micro_config, train_data, fresh_tuning: Path, monkeypatch) -> None:
    chosen = trained.tuning
    assert set(chosen.values()) == {"contiguous", "gemm"}
    assert tuning.choices(trained.ema.averaged) == chosen  # the evaluated copy computes with X
    folder = trained.checkpoint_dir(2)
    assert json.loads((folder / "checkpoint.json").read_text())[POLICY_TUNING] == chosen
    # the caches of the loading machine say Y: the defaults, for every shape, on disk too
    monkeypatch.setenv(tuning.CACHE_ENV, str(fresh_tuning))
    tuning.reset_caches()
    monkeypatch.setattr(tuning, "_time_options",
                        lambda layer, *a, **k: {o: float(i + 1) for i, o in
                                                enumerate(layer.options)})
    normalizer = Normalizer.fit([train_data.target.arrays], NORMALIZED_FIELDS)
    other = DiffusionPolicy(micro_config(), normalizer)
    assert set(other.tune(4, mode="measure", min_work=0).values()) == {"channels_last",
                                                                          "native"}
    assert fresh_tuning.is_file()
    policy = load_policy(folder)
    assert tuning.choices(policy) == chosen
    assert all(p.stride() == q.stride() for p, q in zip(
        policy.parameters(), trained.ema.averaged.parameters(), strict=True))
    batch = trained.test_windows.sample(np.arange(2), CAMERAS)
    ema = trained.ema.averaged.eval()
    np.testing.assert_array_equal(
        policy.predict_action(batch, generator=torch.Generator().manual_seed(0)),
        ema.predict_action(batch, generator=torch.Generator().manual_seed(0)))


def test_a_checkpoint_without_the_record_keeps_the_defaults(trained: Trainer) -> None:
    folder = trained.checkpoint_dir(2)
    info_path = folder / "checkpoint.json"
    info = json.loads(info_path.read_text())
    del info[POLICY_TUNING]  # as written before the choices were recorded
    info_path.write_text(json.dumps(info))
    assert set(tuning.choices(load_policy(folder)).values()) == {"channels_last", "native"}
    info[POLICY_TUNING] = {"nowhere": "gemm"}
    info_path.write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match=r"checkpoint.json: 'policy_tuning': tuning "
                                              r"names layer\(s\) the model lacks: nowhere"):
        load_policy(folder)
    info[POLICY_TUNING] = ["gemm"]
    info_path.write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match="must map layer names to choices"):
        load_policy(folder)


def test_a_resumed_run_keeps_its_kernels_on_both_copies(trained: Trainer, micro_config,  # type: ignore[no-untyped-def]
                                                        train_data, tmp_path: Path) -> None:
    resumed = Trainer(micro_config(), _config().replace(steps=3),
                      train_data, tmp_path / "run")
    assert resumed.resume()
    assert resumed.tuning == trained.tuning
    assert tuning.choices(resumed.policy) == tuning.choices(resumed.ema.averaged) \
        == trained.tuning
