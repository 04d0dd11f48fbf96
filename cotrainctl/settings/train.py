"""The training settings: optimisation, checkpoints, logging, seed and device of one run."""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import Field

from cotrainctl.settings.common import (
    MAX_BATCH_SIZE,
    MAX_CHECKPOINTS,
    MAX_LR,
    MAX_SEED,
    MAX_STEPS,
    MAX_WEIGHT_DECAY,
    Device,
    Settings,
)


class TrainSettings(Settings):
    """How one policy is trained: optimisation, checkpoints, logging, seed and device.

    The recipe's ``train:`` section (less the sweep's α and normalizer), the ``train`` and
    ``finetune`` task params and the trainer's config all are this model. A new training knob
    is one field here (in :attr:`named_when_set` too, so that the plans made before it keep
    their task ids)."""

    #: fields a task's params name only when they differ from their default: those added after
    #: the first plans were shipped, so that those plans keep their task ids
    named_when_set: ClassVar[tuple[str, ...]] = ("log_every", "grad_clip_norm")
    #: fields a task's params and the trainer's config must be given: the defaults here are
    #: the recipe's, not a default of one training
    given: ClassVar[tuple[str, ...]] = ("steps", "batch_size", "lr")

    steps: int = Field(60_000, gt=0, le=MAX_STEPS,
                       description="Optimizer steps (same for every data size).")
    batch_size: int = Field(128, gt=0, le=MAX_BATCH_SIZE)
    lr: float = Field(2e-4, gt=0, le=MAX_LR, allow_inf_nan=False)
    weight_decay: float = Field(1e-6, ge=0, le=MAX_WEIGHT_DECAY, allow_inf_nan=False)
    warmup_steps: int = Field(500, ge=0, le=MAX_STEPS)
    checkpoints: int = Field(4, gt=0, le=MAX_CHECKPOINTS,
                             description="Evenly spaced checkpoints saved.")
    log_every: int = Field(50, gt=0, le=MAX_STEPS,
                           description="Steps between training-loss points (the mean over "
                                       "those steps) in the store, reports and experiment "
                                       "trackers; also used by finetuning. Any other value "
                                       "than 50 is part of the training task ids.")
    grad_clip_norm: float | None = Field(
        None, gt=0, le=1e6, allow_inf_nan=False,
        description="Clip the global gradient norm to this before each optimizer step "
                    "(LeRobot's diffusion policy uses 10). None: no clipping. Part of the "
                    "training task ids when set.")
    seed: int = Field(0, ge=0, le=MAX_SEED)
    device: Device = "auto"
    bf16: bool = False
    compile: bool = False

    def planned(self) -> dict[str, Any]:
        """This model's fields (not a subclass's) as a task's params take them."""
        return {name: getattr(self, name) for name in TrainSettings.model_fields}

    def checkpoint_steps(self) -> list[int]:
        """The evenly spaced checkpoint steps, ending at ``steps``."""
        return sorted({round(self.steps * (k + 1) / self.checkpoints)
                       for k in range(self.checkpoints)})
