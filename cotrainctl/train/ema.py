"""Exponential moving average of the policy weights (the weights that are evaluated).

The decay warms up as ``1 − (1 + step)^−power``, clipped to ``max_decay`` (the schedule of
Diffusion Policy's EMAModel, power 0.75, max 0.9999): early averages forget the random
initialisation quickly, late ones average over thousands of steps.

One update is two multi-tensor kernels: a ``lerp`` over all parameters (avg ← avg + (1 − d)·
(p − avg), one pass over the weights instead of a multiply and an add) and a copy of all
buffers. The decay is a Python number, so an update never waits on the device.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


class EMA:
    """Keeps ``averaged``, an EMA copy of a model.

    Args:
        model: the trained model (not modified).
        power: warm-up exponent of the decay.
        max_decay: upper bound of the decay.
    """

    def __init__(self, model: nn.Module, power: float = 0.75, max_decay: float = 0.9999) -> None:
        if not 0 < max_decay < 1:
            raise ValueError(f"EMA max_decay must be in (0, 1); got {max_decay}")
        self.averaged = copy.deepcopy(model).eval()
        self.averaged.requires_grad_(False)
        self.power = power
        self.max_decay = max_decay
        self.step_count = 0

    def decay(self) -> float:
        """The decay applied at the next update."""
        step = self.step_count - 1
        if step <= 0:
            return 0.0
        return min(self.max_decay, 1.0 - (1.0 + step) ** -self.power)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Blend the model's current weights into the average."""
        decay = self.decay()
        averaged: list[torch.Tensor] = list(self.averaged.parameters())
        current = [p.detach() for p in model.parameters()]
        if len(averaged) != len(current):
            raise ValueError("EMA: the model's parameters differ from the averaged copy's")
        if decay == 0.0:
            torch._foreach_copy_(averaged, current)
        else:
            torch._foreach_lerp_(averaged, current, 1.0 - decay)
        averaged_buffers = list(self.averaged.buffers())
        buffers = list(model.buffers())
        if len(averaged_buffers) != len(buffers):
            raise ValueError("EMA: the model's buffers differ from the averaged copy's")
        if buffers:
            torch._foreach_copy_(averaged_buffers, buffers)
        self.step_count += 1
