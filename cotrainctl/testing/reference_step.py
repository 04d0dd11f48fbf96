"""The plain training step anyone would write, to check the trainer's fast step against.

The trainer's fast path uses per-shape memory formats and conv kernels
(:mod:`cotrainctl.policy.tuning`), fused AdamW, a ``lerp`` EMA and losses read from the device
only when logged. :func:`plain_steps` is the textbook step on the same trainer: default
kernels (as the trainer was built), per-tensor AdamW and an EMA loop over the parameters.
``tests/train/test_fast_path.py`` compares a few steps of both; ``bench/bench_numerics.py``
compares their loss curves over hundreds of steps against the spread between training seeds.
"""

from __future__ import annotations

import torch

from cotrainctl.train.trainer import Trainer


def plain_steps(trainer: Trainer, steps: int) -> list[float]:
    """Run ``steps`` plain optimizer steps on ``trainer``; the denoising loss of each."""
    config = trainer.config
    params = list(trainer.policy.parameters())
    optimizer = torch.optim.AdamW(params, lr=config.lr, betas=config.betas,
                                  weight_decay=config.weight_decay, foreach=False)
    trainer.scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, trainer.scheduler.lr_lambdas[0])
    averaged = list(trainer.ema.averaged.parameters())
    losses = []
    for _ in range(steps):
        batch, domains = trainer.next_batch()
        loss, denoising, _ = trainer._compute_loss(batch, domains)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        trainer.scheduler.step()
        decay = trainer.ema.decay()
        with torch.no_grad():
            for average, param in zip(averaged, params, strict=True):
                average.mul_(decay).add_(param, alpha=1.0 - decay)
        trainer.ema.step_count += 1
        losses.append(float(denoising.detach()))
    return losses
