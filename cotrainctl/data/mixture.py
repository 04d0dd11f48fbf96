"""α-mixture sampling of training windows from a target and a sim dataset.

Each sample comes from the target dataset with probability α and from the sim dataset
otherwise; α = 1 and α = 0 use one dataset only. The draw is seeded and its full state
round-trips through JSON, so a resumed training run continues the same sequence of batches.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cotrainctl.domains import SIM_DOMAIN, TARGET_DOMAIN, check_alpha, natural_alpha  # noqa: F401


@dataclass(frozen=True)
class MixtureDraw:
    """One batch worth of draws: the domain of each sample and its window index in that domain."""

    domains: np.ndarray  # (B,) int64, TARGET_DOMAIN or SIM_DOMAIN
    indices: np.ndarray  # (B,) int64 window index inside the sample's own dataset


class MixtureSampler:
    """Draws (domain, window) pairs: target with probability α, else sim.

    Args:
        n_target: number of windows in the target dataset (0 if absent).
        n_sim: number of windows in the sim dataset (0 if absent).
        alpha: probability of a target sample, in [0, 1].
        seed: seed of the sampler's own generator.
    """

    def __init__(self, n_target: int, n_sim: int, alpha: float, seed: int = 0) -> None:
        check_alpha(alpha)
        if alpha > 0 and n_target <= 0:
            raise ValueError(f"alpha={alpha} draws target samples but the target dataset has "
                             f"{n_target} windows")
        if alpha < 1 and n_sim <= 0:
            raise ValueError(f"alpha={alpha} draws sim samples but the sim dataset has "
                             f"{n_sim} windows")
        self.n_target = int(n_target)
        self.n_sim = int(n_sim)
        self.alpha = float(alpha)
        self._rng = np.random.default_rng(seed)

    def draw(self, batch_size: int) -> MixtureDraw:
        """Draw one batch of samples (with replacement)."""
        if batch_size <= 0:
            raise ValueError(f"batch_size must be > 0; got {batch_size}")
        if self.alpha >= 1.0:
            is_target = np.ones(batch_size, dtype=bool)
        elif self.alpha <= 0.0:
            is_target = np.zeros(batch_size, dtype=bool)
        else:
            is_target = self._rng.random(batch_size) < self.alpha
        uniform = self._rng.random(batch_size)
        sizes = np.where(is_target, self.n_target, self.n_sim)
        indices = np.minimum((uniform * sizes).astype(np.int64), np.maximum(sizes - 1, 0))
        domains = np.where(is_target, TARGET_DOMAIN, SIM_DOMAIN).astype(np.int64)
        return MixtureDraw(domains=domains, indices=indices)

    def state_dict(self) -> dict[str, Any]:
        """JSON-ready state (sizes, α and the generator's bit state)."""
        return {"n_target": self.n_target, "n_sim": self.n_sim, "alpha": self.alpha,
                "rng": _jsonable(self._rng.bit_generator.state)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`state_dict`; sizes and α must match."""
        for key in ("n_target", "n_sim", "alpha"):
            if state[key] != getattr(self, key):
                raise ValueError(f"mixture sampler state has {key}={state[key]}, this sampler "
                                 f"has {getattr(self, key)}; the data or α changed")
        self._rng.bit_generator.state = state["rng"]


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, np.integer):
        return int(value)
    return value
