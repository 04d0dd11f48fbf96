"""Trainer configuration. Imports no torch."""

from __future__ import annotations

from typing import Any

from pydantic import Field, model_validator

from cotrainctl.domains import check_alpha
from cotrainctl.settings.common import Device, require_given
from cotrainctl.settings.train import TrainSettings

__all__ = ["Device", "TrainerConfig"]


class TrainerConfig(TrainSettings):
    """The settings of one training run (:class:`~cotrainctl.settings.train.TrainSettings`:
    steps, batch size, lr, weight decay, warm-up, checkpoints, logging, gradient clipping, seed,
    device, bf16, compile) and what only the trainer decides.

    Attributes:
        alpha: probability that a sample comes from the target dataset.
        betas: AdamW betas.
        tune: pick, at start-up, the memory format / convolution kernel per layer shape of
            the policy (:mod:`cotrainctl.policy.tuning`: measured, at most a few seconds, or
            guessed, as ``$COTRAINCTL_TUNING`` says; cached per process and machine); off,
            every layer keeps its default (NHWC vision stages, PyTorch's conv1d).
        ema_power: EMA warm-up power.
        ema_max_decay: EMA maximum decay.
        save_every: steps between resumable states besides the checkpoints.
        test_samples: held-out target windows used by the offline metrics (evenly spaced).
        eval_batch_size: batch size of the offline metrics.
    """

    alpha: float = 1.0
    betas: tuple[float, float] = (0.95, 0.999)
    tune: bool = True
    ema_power: float = Field(0.75, gt=0, allow_inf_nan=False)
    ema_max_decay: float = Field(0.9999, ge=0, le=1, allow_inf_nan=False)
    save_every: int = Field(200, gt=0)
    test_samples: int = Field(256, gt=0)
    eval_batch_size: int = Field(64, gt=0)

    @model_validator(mode="after")
    def _consistent(self) -> TrainerConfig:
        require_given(self, TrainSettings.given, "a trainer config")
        if self.checkpoints > self.steps:
            raise ValueError(f"train.checkpoints ({self.checkpoints}) must be <= train.steps "
                             f"({self.steps})")
        check_alpha(self.alpha, "train.alpha")
        if not all(0 <= b < 1 for b in self.betas):
            raise ValueError(f"train.betas must be in [0, 1); got {list(self.betas)}")
        return self

    @classmethod
    def of(cls, settings: TrainSettings, **values: Any) -> TrainerConfig:
        """The config of a training with ``settings`` (a task's params, or any model that is
        :class:`TrainSettings`) and ``values``: the trainer's own (``alpha``, …) or settings
        that replace those of ``settings``."""
        return cls(**{**settings.planned(), **values})

    def replace(self, **changes: Any) -> TrainerConfig:
        """This config with ``changes``, validated as a new one (``model_copy`` is not)."""
        return type(self).model_validate({**self.model_dump(), **changes})

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")
