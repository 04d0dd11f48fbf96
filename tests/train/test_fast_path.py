"""The fast training step computes what the plain one computes.

The fast path is: per-shape memory formats and conv kernels (:mod:`cotrainctl.policy.tuning`),
fused AdamW, a ``lerp`` EMA, one-gather crops and losses read from the device only when logged.
The reference is the step anyone would write: default kernels, per-tensor AdamW, an EMA loop.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from cotrainctl.data.normalizer import Normalizer
from cotrainctl.policy import tuning
from cotrainctl.policy.model import NORMALIZED_FIELDS, DiffusionPolicy
from cotrainctl.testing.reference_step import plain_steps
from cotrainctl.train.config import TrainerConfig
from cotrainctl.train.trainer import Trainer, match_state_layouts

STEPS = 4


@pytest.fixture
def normalizer(train_data) -> Normalizer:
    return Normalizer.fit([train_data.target.arrays], NORMALIZED_FIELDS)


def _config(**overrides) -> TrainerConfig:
    values = {"steps": STEPS, "batch_size": 8, "lr": 1e-3, "alpha": 0.5, "warmup_steps": 2,
              "checkpoints": 1, "save_every": 1000, "log_every": 2, "test_samples": 4,
              "device": "cpu", "tune": False}
    values.update(overrides)
    return TrainerConfig(**values)


def _alternatives(module: torch.nn.Module) -> dict[str, str]:
    """Every tunable layer set to its non-default option (so that each is exercised)."""
    chosen = {name: layer.options[1] for name, layer in tuning.tunables(module)}
    tuning.apply(module, chosen)
    return chosen


@pytest.mark.parametrize("strategy", ["vanilla", "cfg"])
def test_fast_step_matches_the_plain_reference_step(tmp_path, micro_config, train_data,
                                                    strategy) -> None:
    config = micro_config(strategy)
    fast = Trainer(config, _config(), train_data, tmp_path / "fast")
    chosen = _alternatives(fast.policy)
    assert set(chosen.values()) == {"contiguous", "gemm"}
    plain = Trainer(config, _config(), train_data, tmp_path / "plain")
    fast_losses = [float(fast.optimizer_step()) for _ in range(STEPS)]
    plain_losses = plain_steps(plain, STEPS)
    np.testing.assert_allclose(fast_losses, plain_losses, rtol=2e-3)
    assert len(set(fast_losses)) == STEPS  # the weights moved: not one loss repeated
    for (name, a), b in zip(fast.ema.averaged.named_parameters(),
                            plain.ema.averaged.parameters(), strict=True):
        if name.endswith("heatmaps.bias"):
            # the spatial softmax ignores a shift of its logits: that gradient is rounding
            # noise, which Adam scales up to full-size steps in either implementation
            continue
        torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-4, msg=name)


def test_memory_formats_and_conv_kernels_keep_the_outputs(normalizer, micro_config) -> None:
    torch.manual_seed(0)
    policy = DiffusionPolicy(micro_config("one_hot"), normalizer).train()
    batch = policy.sample_batch(6)
    batch = {k: (torch.randint(0, 256, v.shape, dtype=torch.uint8) if v.dtype == torch.uint8
                 else torch.rand(v.shape)) for k, v in batch.items()}
    domains = torch.tensor([0, 1, 0, 1, 1, 0])

    def loss_and_grads() -> tuple[torch.Tensor, list[torch.Tensor]]:
        policy.zero_grad(set_to_none=True)
        generator = torch.Generator().manual_seed(3)
        embedding = policy.embed(batch, generator)
        cond = policy.conditioning(embedding, policy.domain_code(domains))
        loss = policy.training_loss(batch, cond, generator).mean()
        loss.backward()
        return loss.detach(), [p.grad.clone() for p in policy.parameters()]

    loss, grads = loss_and_grads()
    _alternatives(policy)
    loss_alt, grads_alt = loss_and_grads()
    torch.testing.assert_close(loss_alt, loss, rtol=1e-5, atol=1e-6)
    for a, b in zip(grads_alt, grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-5)


@pytest.mark.parametrize(("stride", "padding", "kernel", "bias"),
                         [(1, 2, 5, True), (2, 1, 3, True), (1, 0, 1, False)])
def test_gemm_conv1d_is_conv1d(stride, padding, kernel, bias) -> None:
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(3, 7, 16, generator=generator)
    weight = torch.randn(5, 7, kernel, generator=generator)
    b = torch.randn(5, generator=generator) if bias else None
    torch.testing.assert_close(tuning.gemm_conv1d(x, weight, b, stride, padding),
                               F.conv1d(x, weight, b, stride, padding), rtol=1e-5, atol=1e-5)


def test_tune_measures_each_shape_once(normalizer, micro_config, monkeypatch) -> None:
    timed: list[tuple] = []
    measure = tuning._time_options

    def counting(layer, shape, device, backward, **options):
        timed.append((layer.signature(), shape))
        return measure(layer, shape, device, backward, **options)

    monkeypatch.setattr(tuning, "_CACHE", {})
    monkeypatch.setattr(tuning, "_time_options", counting)
    first = DiffusionPolicy(micro_config(), normalizer)
    chosen = first.tune(4, mode="measure", min_work=0, budget_s=None)  # every shape timed
    layers = dict(tuning.tunables(first))
    assert chosen.keys() == layers.keys() and len(chosen) > 10
    assert all(choice in layers[name].options for name, choice in chosen.items())
    assert 0 < len(timed) == len(set(timed)) < len(chosen)  # the two cameras share shapes
    count = len(timed)
    second = DiffusionPolicy(micro_config(), normalizer)
    assert second.tune(4, mode="measure", min_work=0) == chosen and len(timed) == count  # cached
    with pytest.raises(ValueError, match="lacks: nowhere"):
        tuning.apply(second, {"nowhere": "gemm"})
    with pytest.raises(ValueError, match="must be one of native, gemm; got 'fast'"):
        tuning.apply(second, {"unet.final_conv": "fast"})


def test_loaded_moments_take_the_parameter_layout() -> None:
    """Saved moments are NCHW; the fused kernel must not pair them with NHWC weights."""

    def two_steps(kernel: dict, relayout: bool) -> torch.Tensor:
        torch.manual_seed(0)
        param = torch.nn.Parameter(torch.randn(4, 3, 5, 5).contiguous(
            memory_format=torch.channels_last))
        grad = torch.randn(4, 3, 5, 5, generator=torch.Generator().manual_seed(1))
        optimizer = torch.optim.AdamW([param], lr=0.1, **kernel)
        param.grad = grad.contiguous(memory_format=torch.channels_last)
        optimizer.step()
        saved = optimizer.state_dict()
        for entry in saved["state"].values():  # as the checkpoint stores them
            entry.update({k: v.contiguous() for k, v in entry.items() if v.ndim == 4})
        resumed = torch.optim.AdamW([param], lr=0.1, **kernel)
        resumed.load_state_dict(saved)
        if relayout:
            match_state_layouts(resumed)
        param.grad = (2 * grad).contiguous(memory_format=torch.channels_last)
        resumed.step()
        return param.detach().clone()

    plain = two_steps({"foreach": False}, relayout=False)
    fused = two_steps({"fused": True, "foreach": False}, relayout=True)
    torch.testing.assert_close(fused, plain, rtol=1e-5, atol=1e-6)


def test_losses_are_read_at_logging_and_the_choices_saved(tmp_path, micro_config,
                                                          train_data) -> None:
    logged: dict[int, float] = {}

    def on_metric(name: str, value: float, step: int) -> None:
        if name == "train_loss":
            logged[step] = value

    config = micro_config()
    trainer = Trainer(config, _config(tune=True), train_data, tmp_path / "a",
                      on_metric=on_metric)
    result = trainer.run()
    assert trainer.tuning == tuning.choices(trainer.policy) and trainer.tuning
    again = Trainer(config, _config(tune=True), train_data, tmp_path / "b")
    losses = [again.train_step() for _ in range(STEPS)]
    assert logged == {2: float(np.mean(losses[:2])), 4: float(np.mean(losses[2:]))}
    assert result.final_loss == losses[-1]
    state = json.loads((tmp_path / "a" / "checkpoints" / str(STEPS) / "state.json").read_text())
    assert state["tuning"] == trainer.tuning
    # the evaluated EMA copy computes with the same kernels, which its checkpoint records
    assert tuning.choices(trainer.ema.averaged) == trainer.tuning
    info = json.loads((tmp_path / "a" / "checkpoints" / str(STEPS) / "checkpoint.json")
                      .read_text())
    assert info["policy_tuning"] == trainer.tuning
