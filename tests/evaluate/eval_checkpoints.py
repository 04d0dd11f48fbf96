"""Tiny, randomly initialised diffusion-policy checkpoints in the training-output layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_tiny_train_output(root: Path, steps=(10, 20), image_size: int = 40) -> Path:
    """``root/checkpoints/<step>/`` for each step; returns ``root``."""
    import torch

    from cotrainctl.data.normalizer import Normalizer
    from cotrainctl.policy.config import PolicyConfig
    from cotrainctl.policy.model import DiffusionPolicy
    from cotrainctl.train.checkpoint import CheckpointContents, write_checkpoint

    rng = np.random.default_rng(0)
    normalizer = Normalizer.fit([{"state": rng.uniform(0.3, 0.8, (50, 3)),
                                  "target": rng.uniform(-0.1, 0.1, (50, 3)),
                                  "action": rng.uniform(0.3, 0.8, (50, 2))}],
                                ("state", "target", "action"))
    config = PolicyConfig.from_preset("tiny", image_size=image_size)
    for step in steps:
        torch.manual_seed(step)
        policy = DiffusionPolicy(config, normalizer)
        write_checkpoint(root / "checkpoints" / str(step), CheckpointContents(
            config=config, normalizer=normalizer, ema_weights=policy.state_dict(),
            info={"step": step}))
    return root
