"""The trainer's EMA and LR schedule against the ones diffusers ships.

* LR schedule: the trainer uses ``diffusers.optimization.get_cosine_schedule_with_warmup``
  (:func:`cotrainctl.train.trainer.lr_schedule`); these tests pin that its learning rates are
  the hand-written formula's, bit for bit, at every step a run takes, and that a scheduler
  state saved with the hand-written schedule resumes on diffusers'.
* EMA: :class:`cotrainctl.train.ema.EMA` stays hand-written. Two copies of one model trained
  side by side show why: ``diffusers.training_utils.EMAModel`` with the same power (0.75)
  and maximum (0.9999) counts an update before computing its decay, so its decays run one
  update ahead (0, 0.405, 0.561, … against 0, 0, 0.405, …, Diffusion Policy's own
  EMAModel's) and the averages differ by up to 4e-3 on the model below. With
  ``update_after_step=1`` the decays are the same numbers, and the averages agree to
  1e-9 (float32 weights of size ~0.1–1), not bit for bit: its warm-up steps compute
  ``s − (s − p)`` instead of copying ``p`` and its update is ``s − w·(s − p)`` instead of
  ``lerp``. Per-update cost on one CPU thread, medians of updates timed in turn
  (``python tests/train/test_library_equivalence.py`` measures both in one run; a loaded
  2-core machine): diffusers / ours 1.0 for the MLP below (6 k parameters, 6 tensors),
  1.1–2.8 for the micro test policy (1.7 M parameters, 224 tensors), 3.5–4.1 for the
  ``tiny`` preset (6 M, 272 tensors), 7–11 for 1 M parameters in 32 wide tensors
  (``_foreach_sub`` allocates a temporary of every weight per update).
"""

from __future__ import annotations

import math
import statistics
import time

import pytest
import torch
from diffusers.training_utils import EMAModel
from torch import nn

from cotrainctl.train.ema import EMA
from cotrainctl.train.state import load_scheduler_state, scheduler_state
from cotrainctl.train.trainer import cosine_with_warmup, lr_schedule

STEPS = 200


def handwritten_factor(warmup_steps: int, total_steps: int):
    """The multiplier the trainer computed by hand before it used diffusers' schedule."""

    def factor(step: int) -> float:
        if step < warmup_steps:
            return step / max(1, warmup_steps)
        progress = (step - warmup_steps) / max(1, total_steps - warmup_steps)
        return max(0.0, 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress))))

    return factor


def _optimizer(lr: float = 1e-3) -> torch.optim.Optimizer:
    return torch.optim.AdamW([nn.Parameter(torch.zeros(3))], lr=lr)


def _lrs(scheduler: torch.optim.lr_scheduler.LRScheduler, steps: int) -> list[float]:
    optimizer = scheduler.optimizer
    lrs = [optimizer.param_groups[0]["lr"]]
    for _ in range(steps):
        optimizer.step()
        scheduler.step()
        lrs.append(optimizer.param_groups[0]["lr"])
    return lrs


@pytest.mark.parametrize(("warmup", "total"), [
    (0, 1), (0, 10), (3, 8), (10, 110), (500, 20_000), (7, 7), (9, 5), (1, 1000),
])
def test_diffusers_cosine_schedule_is_the_handwritten_one(warmup: int, total: int) -> None:
    old = torch.optim.lr_scheduler.LambdaLR(_optimizer(), handwritten_factor(warmup, total))
    new = lr_schedule(_optimizer(), warmup, total)
    assert _lrs(new, total) == _lrs(old, total)  # every step's rate, exactly
    factor, reference = cosine_with_warmup(warmup, total), handwritten_factor(warmup, total)
    assert [factor(s) for s in range(total + 1)] == [reference(s) for s in range(total + 1)]


def test_schedule_pinned_values() -> None:
    factor = cosine_with_warmup(10, 110)
    assert [factor(s) for s in (0, 5, 10, 60, 110)] == [0.0, 0.5, 1.0, 0.5, 0.0]
    assert factor(35) == 0.8535533905932737
    # past the last step diffusers' cosine rises again (the hand-written one stayed at 0);
    # no run steps past it
    assert factor(160) == 0.4999999999999999 and handwritten_factor(10, 110)(160) == 0.0


def test_scheduler_state_of_the_handwritten_schedule_resumes() -> None:
    old = torch.optim.lr_scheduler.LambdaLR(_optimizer(), handwritten_factor(5, 40))
    _lrs(old, 17)
    saved = scheduler_state(old)
    new = lr_schedule(_optimizer(), 5, 40)
    load_scheduler_state(new, saved)
    assert scheduler_state(new) == saved
    assert _lrs(new, 23)[1:] == _lrs(old, 23)[1:]


def _model() -> nn.Module:
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(16, 64), nn.Mish(), nn.Linear(64, 64), nn.Mish(),
                          nn.Linear(64, 8))
    model.register_buffer("scale", torch.ones(8))
    return model


def _side_by_side(update_after_step: int, steps: int = STEPS
                  ) -> tuple[list[tuple[float, float]], list[float], EMA, nn.Module]:
    """Train one model; update both averages after every step.

    Returns each update's (our decay, diffusers' decay), the largest weight difference after
    each update, our EMA and the model.
    """
    model = _model()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-2)
    ours = EMA(model, power=0.75, max_decay=0.9999)
    theirs = EMAModel(model.parameters(), decay=0.9999, use_ema_warmup=True, power=0.75,
                      inv_gamma=1.0, update_after_step=update_after_step, foreach=True)
    generator = torch.Generator().manual_seed(1)
    decays, differences = [], []
    for _ in range(steps):
        x = torch.randn(32, 16, generator=generator)
        y = torch.randn(32, 8, generator=generator)
        loss = ((model(x) - y) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        decay = ours.decay()
        ours.update(model)
        theirs.step(model.parameters())
        decays.append((decay, float(theirs.cur_decay_value)))
        differences.append(max(float((a - b).abs().max()) for a, b in
                               zip(ours.averaged.parameters(), theirs.shadow_params, strict=True)))
    return decays, differences, ours, model


def test_diffusers_ema_decay_runs_one_update_ahead() -> None:
    decays, differences, _, _ = _side_by_side(update_after_step=0)
    first = 1 - 2**-0.75
    assert [d for d, _ in decays[:3]] == [0.0, 0.0, first]  # Diffusion Policy's schedule
    assert [d for _, d in decays[:3]] == [0.0, first, 1 - 3**-0.75]
    assert [d for _, d in decays[:-1]] == [d for d, _ in decays[1:]]  # shifted by one update
    assert max(differences) > 1e-3


def test_diffusers_ema_one_step_later_matches_within_float_rounding() -> None:
    decays, differences, _, _ = _side_by_side(update_after_step=1)
    assert all(ours == theirs for ours, theirs in decays)
    # a few float32 rounding steps: s − (s − p) is not p, s − w·(s − p) is not lerp
    assert 0.0 < max(differences) < 1e-7


def test_ours_copies_buffers_diffusers_tracks_parameters_only() -> None:
    _, _, ours, model = _side_by_side(update_after_step=1, steps=3)
    theirs = EMAModel(model.parameters(), use_ema_warmup=True, power=0.75)
    model.scale.fill_(2.0)  # e.g. a refitted normalizer scale held as a buffer
    ours.update(model)
    theirs.step(model.parameters())
    assert torch.equal(ours.averaged.scale, model.scale)
    assert len(theirs.shadow_params) == len(list(model.parameters()))  # no buffers


def test_ema_resumed_from_a_state_dict_continues_bit_for_bit() -> None:
    """The averaged copy's parameter list is taken once: loading weights (a resume) keeps it."""
    model = _model()
    straight = EMA(model)
    for _ in range(5):
        straight.update(model)
    fresh = _model()
    with torch.no_grad():
        for param in fresh.parameters():
            param.zero_()
    resumed = EMA(fresh)
    resumed.averaged.load_state_dict(straight.averaged.state_dict())
    resumed.step_count = straight.step_count
    with torch.no_grad():
        for param in model.parameters():
            param.add_(0.25)
    for _ in range(3):
        straight.update(model)
        resumed.update(model)
    for (name, a), b in zip(straight.averaged.state_dict().items(),
                            resumed.averaged.state_dict().values(), strict=True):
        assert torch.equal(a, b), name


def _update_cost(model: nn.Module, updates: int = 200) -> tuple[float, float]:
    """Median seconds per update of ours and of diffusers' (foreach) on ``model``, the two
    timed in turn, update by update (a loaded machine slows both alike)."""
    ours = EMA(model)
    theirs = EMAModel(model.parameters(), decay=0.9999, use_ema_warmup=True, power=0.75,
                      update_after_step=1, foreach=True)
    mine, diffusers = [], []
    for _ in range(updates):
        start = time.perf_counter()
        ours.update(model)
        middle = time.perf_counter()
        theirs.step(model.parameters())
        mine.append(middle - start)
        diffusers.append(time.perf_counter() - middle)
    return statistics.median(mine[5:]), statistics.median(diffusers[5:])


def _policy(config) -> nn.Module:
    import numpy as np

    from cotrainctl.data.normalizer import Normalizer
    from cotrainctl.policy.registry import build_policy

    rng = np.random.default_rng(0)
    fields = {key: rng.random((10, dim)).astype(np.float32)
              for key, dim in (("state", 3), ("target", 3), ("action", 2))}
    return build_policy(config, Normalizer.fit([fields], ("state", "target", "action")))


if __name__ == "__main__":  # per-update cost, one CPU thread
    from conftest import _config  # tests/train/conftest.py: the micro test policy

    from cotrainctl.policy.config import PolicyConfig

    torch.set_num_threads(1)
    for name, model in (("mlp", _model()),
                        ("wide", nn.Sequential(*[nn.Linear(256, 256) for _ in range(16)])),
                        ("micro policy", _policy(_config())),
                        ("tiny preset", _policy(PolicyConfig.from_preset("tiny")))):
        tensors = len(list(model.parameters()))
        size = sum(p.numel() for p in model.parameters())
        mine, diffusers = _update_cost(model)
        print(f"{name} ({size:,} parameters, {tensors} tensors): ours {mine * 1e6:.1f} µs, "
              f"diffusers {diffusers * 1e6:.1f} µs, diffusers / ours {diffusers / mine:.2f}")
