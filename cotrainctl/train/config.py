"""Trainer configuration. Imports no torch."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal, get_args

from cotrainctl.domains import check_alpha

Device = Literal["auto", "cpu", "cuda"]


@dataclass(frozen=True)
class TrainerConfig:
    """Optimisation, mixing, checkpointing and device settings of one training run.

    Attributes:
        steps: optimizer steps (fixed, whatever the data size).
        batch_size: samples per step.
        lr: peak learning rate of AdamW (after warm-up, then cosine decay to 0).
        alpha: probability that a sample comes from the target dataset.
        weight_decay: AdamW weight decay.
        betas: AdamW betas.
        warmup_steps: linear warm-up steps of the learning rate.
        checkpoints: evenly spaced checkpoints kept (the last one is at ``steps``).
        seed: seeds the model initialisation, the sampler, the noise and the crops.
        device: ``auto`` (CUDA if available), ``cpu`` or ``cuda``.
        bf16: bfloat16 autocast of the forward pass.
        compile: ``torch.compile`` the loss computation.
        tune: pick, at start-up, the memory format / convolution kernel per layer shape of
            the policy (:mod:`cotrainctl.policy.tuning`: measured, at most a few seconds, or
            guessed, as ``$COTRAINCTL_TUNING`` says; cached per process and machine); off,
            every layer keeps its default (NHWC vision stages, PyTorch's conv1d).
        ema_power: EMA warm-up power.
        ema_max_decay: EMA maximum decay.
        log_every: steps between ``train_loss`` metrics (mean over those steps).
        save_every: steps between resumable states besides the checkpoints.
        test_samples: held-out target windows used by the offline metrics (evenly spaced).
        eval_batch_size: batch size of the offline metrics.
    """

    steps: int
    batch_size: int
    lr: float
    alpha: float = 1.0
    weight_decay: float = 1e-6
    betas: tuple[float, float] = (0.95, 0.999)
    warmup_steps: int = 500
    checkpoints: int = 4
    seed: int = 0
    device: Device = "auto"
    bf16: bool = False
    compile: bool = False
    tune: bool = True
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    log_every: int = 50
    save_every: int = 200
    test_samples: int = 256
    eval_batch_size: int = 64

    def validate(self) -> TrainerConfig:
        """Check every field; raise ValueError naming the first bad one. Returns self."""
        for name in ("steps", "batch_size", "checkpoints", "log_every", "save_every",
                     "test_samples", "eval_batch_size"):
            if getattr(self, name) <= 0:
                raise ValueError(f"train.{name} must be > 0; got {getattr(self, name)}")
        if self.checkpoints > self.steps:
            raise ValueError(f"train.checkpoints ({self.checkpoints}) must be <= train.steps "
                             f"({self.steps})")
        if self.lr <= 0:
            raise ValueError(f"train.lr must be > 0; got {self.lr}")
        check_alpha(self.alpha, "train.alpha")
        if self.weight_decay < 0 or self.warmup_steps < 0:
            raise ValueError("train.weight_decay and train.warmup_steps must be >= 0; got "
                             f"{self.weight_decay} and {self.warmup_steps}")
        if self.device not in get_args(Device):
            raise ValueError(f"train.device must be one of {', '.join(get_args(Device))}; "
                             f"got {self.device!r}")
        if not all(0 <= b < 1 for b in self.betas):
            raise ValueError(f"train.betas must be in [0, 1); got {list(self.betas)}")
        return self

    def checkpoint_steps(self) -> list[int]:
        """The evenly spaced checkpoint steps, ending at ``steps``."""
        return sorted({round(self.steps * (k + 1) / self.checkpoints)
                       for k in range(self.checkpoints)})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
