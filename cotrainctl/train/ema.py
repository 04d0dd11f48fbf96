"""Exponential moving average of the policy weights (the weights that are evaluated).

The decay warms up as ``1 − (1 + step)^−power``, clipped to ``max_decay`` (the schedule of
Diffusion Policy's EMAModel, power 0.75, max 0.9999): early averages forget the random
initialisation quickly, late ones average over thousands of steps.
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
        averaged = list(self.averaged.parameters())
        current = [p.detach() for p in model.parameters()]
        if len(averaged) != len(current):
            raise ValueError("EMA: the model's parameters differ from the averaged copy's")
        torch._foreach_mul_(averaged, decay)
        torch._foreach_add_(averaged, current, alpha=1.0 - decay)
        for averaged_buffer, buffer in zip(self.averaged.buffers(), model.buffers(), strict=True):
            averaged_buffer.copy_(buffer)
        self.step_count += 1
