"""Exponential moving average of the policy weights (the weights that are evaluated).

The decay warms up as ``1 − (1 + step)^−power``, clipped to ``max_decay`` (the schedule of
Diffusion Policy's EMAModel, power 0.75, max 0.9999): early averages forget the random
initialisation quickly, late ones average over thousands of steps.

One update is two multi-tensor kernels: a ``lerp`` over all parameters (avg ← avg + (1 − d)·
(p − avg), one pass over the weights instead of a multiply and an add) and a copy of all
buffers. The decay is a Python number, so an update never waits on the device. The averaged
copy's parameter list is taken once (walking the module tree for it, and detaching every
parameter, cost more than half as much as the ``lerp`` itself for the micro test policy's
224 tensors).

Why not ``diffusers.training_utils.EMAModel`` (diffusers 0.43;
``tests/train/test_library_equivalence.py`` trains one model and updates both side by side):

* its decay differs: it counts an update before computing the decay, so with the same power
  and maximum its decays run one update ahead (0, 0.405, 0.561, … against this schedule's
  0, 0, 0.405, …); the averages differ by up to 4e-3 over 200 updates of the test's model;
* with ``update_after_step=1`` the decays are the same, but the weights are not the same
  bits (within 1e-9 on that model): its warm-up updates compute ``s − (s − p)`` instead of
  copying ``p``, and it updates with ``s − w·(s − p)`` instead of ``lerp``; the evaluated
  weights, the offline metrics and the checkpoints written would change in their last bits;
* it averages parameters only and holds them as a list of tensors, not a module: the
  evaluated policy (``averaged``, a full module with its buffers) and the checkpoints'
  ``ema_weights`` (that module's ``state_dict``) would need a ``copy_to`` into a module and
  the buffers kept apart;
* it is not faster: per update on one CPU thread (medians of updates timed in turn, a loaded
  2-core machine; diffusers / this) 1.0 for a 6 k-parameter MLP (6 tensors), 1.1–2.8 for
  the micro test policy (1.7 M parameters, 224 tensors), 3.5–4.1 for the ``tiny`` preset
  (6 M, 272 tensors), 7–11 for wide layers (1 M in 32 tensors): its ``_foreach_sub``
  allocates a temporary of every weight per update. (The previous version of this class,
  which walked the module and detached every parameter per update, was 1.2–3.3× slower
  than this one and 0.7–0.8× diffusers' on the two smallest models.)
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
        #: the averaged copy's parameters, listed once: loading a state dict and ``.to()`` keep
        #: the Parameter objects (buffers are not kept by ``.to()``: they are listed each update)
        self._parameters = list(self.averaged.parameters())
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
        averaged = self._parameters
        current = list(model.parameters())  # read under no_grad: no detached views needed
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
