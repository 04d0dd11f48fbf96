"""What the platform asks of a policy class: the contract every registered policy fulfils.

The trainer (:mod:`cotrainctl.train.trainer`), the strategies, checkpoints, evaluation
rollouts, the offline metrics, probes and export call a policy only through the members
listed here; :class:`~cotrainctl.policy.model.DiffusionPolicy` and
:class:`~cotrainctl.policy.act.ActPolicy` both satisfy them. A policy class is registered
in :mod:`cotrainctl.policy.registry` with its config class.

One training step of the trainer is::

    embedding = policy.embed(batch, generator)               # (B, E)
    code = strategy.domain_code(domains, generator)           # policy.domain_code(...)
    cond = policy.conditioning(embedding, code)               # (B, E [+ 2])
    loss = policy.denoising_loss(batch, cond, generator)      # (B,) per-sample training loss

``denoising_loss`` is the hook's name for the per-sample training objective: the diffusion
policy's ε-MSE, ACT's L1 + β·KL. The offline metrics call it on the held-out target windows
(``test_loss``) and call ``sample`` for the action error.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from cotrainctl.data.normalizer import Normalizer


@runtime_checkable
class PolicyConfigLike(Protocol):
    """A policy's config: plain data (no torch), JSON round trip, the horizons and inputs."""

    #: the policy registry's name of the class this config builds
    policy_class: ClassVar[str]
    preset: str
    observations: str
    n_obs_steps: int
    horizon: int
    n_action_steps: int
    action_dim: int
    cameras: tuple[str, ...]
    image_size: int
    strategy: Any

    @property
    def uses_state(self) -> bool: ...

    @property
    def lowdim_obs_keys(self) -> tuple[str, ...]: ...

    @property
    def domain_code_dim(self) -> int: ...

    @property
    def embedding_dim(self) -> int: ...

    def validate(self) -> Any: ...

    def to_dict(self) -> dict[str, Any]: ...

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Any: ...

    @classmethod
    def from_preset(cls, preset: str, *, image_size: int | None = None,
                    strategy: Any = None, observations: str = "pixels",
                    **overrides: Any) -> Any: ...


@runtime_checkable
class Policy(Protocol):
    """A trained or training policy (a ``torch.nn.Module``), as the platform calls it.

    Built as ``cls(config, normalizer)``; weights round-trip through ``state_dict`` (the
    normalizer's statistics are buffers of the module, so they travel with the weights).
    """

    config: Any
    normalizer: Normalizer
    n_obs_steps: int
    n_action_steps: int
    horizon: int
    #: the normalizer as tensors: ``normalize(key, x)`` / ``unnormalize(key, x)``
    norm: Any

    # -- training (the trainer and the strategies) ----------------------------------------
    def embed(self, obs: Mapping[str, Any], generator: Any = None) -> Any:
        """Observation embedding ``(B, embedding_dim)`` (strategies regularize it)."""
        ...

    def domain_code(self, domains: Any, drop: Any = None) -> Any:
        """One-hot domain codes ``(B, 2)``, or None when the strategy uses none."""
        ...

    def conditioning(self, embedding: Any, code: Any) -> Any:
        """What the loss and the sampler condition on: the embedding plus the code, if any."""
        ...

    def denoising_loss(self, batch: Mapping[str, Any], cond: Any, generator: Any) -> Any:
        """Per-sample training loss ``(B,)`` of a batch (its ``action`` chunk included)."""
        ...

    # -- inference (offline metrics, rollouts, probes, export) ------------------------------
    def sample(self, cond: Any, *, uncond: Any = None, cfg_weight: float = 0.0,
               generator: Any = None) -> Any:
        """Normalized action chunks ``(B, horizon, action_dim)`` for a conditioning."""
        ...

    def predict_action(self, obs: Mapping[str, np.ndarray], *, cfg_weight: float | None = None,
                       generator: Any = None) -> np.ndarray:
        """Action chunks ``(B, horizon, action_dim)`` in world units from numpy observations
        with an observation-horizon axis (the rollouts execute ``n_action_steps`` of them)."""
        ...

    def encode_observations(self, obs: Mapping[str, Any]) -> Any:
        """The observation embedding in evaluation mode (probes, kNN attribution)."""
        ...

    def _inference_conditioning(self, obs: Mapping[str, Any]) -> tuple[Any, Any]:
        """``(cond, uncond)`` of target-domain inference (export traces it with ``sample``)."""
        ...

    # -- nn.Module ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: Mapping[str, Any], strict: bool = True) -> Any: ...

    def parameters(self) -> Any: ...

    def to(self, *args: Any, **kwargs: Any) -> Any: ...

    def train(self, mode: bool = True) -> Any: ...

    def eval(self) -> Any: ...


def observation_tensors(config: Any, obs: Mapping[str, Any], device: Any) -> dict[str, Any]:
    """Numpy (or tensor) observations → the newest ``n_obs_steps`` as tensors on ``device``.

    Raises:
        ValueError: naming the observation that is missing or has the wrong shape or dtype.
    """
    import torch

    out = {}
    steps = config.n_obs_steps
    needed = (*config.lowdim_obs_keys, *config.cameras)
    for key in needed:
        if key not in obs:
            raise ValueError(f"observation lacks '{key}' (needs: {', '.join(needed)})")
        value = obs[key] if torch.is_tensor(obs[key]) else torch.as_tensor(np.asarray(obs[key]))
        if value.ndim < 3 or value.shape[1] < steps:
            raise ValueError(f"observation '{key}' must have shape (B, {steps}, ...); got "
                             f"{tuple(value.shape)}")
        if key in config.cameras:
            size = config.image_size
            if tuple(value.shape[2:]) != (size, size, 3) or value.dtype != torch.uint8:
                raise ValueError(f"observation '{key}' must be uint8 (B, {steps}, {size}, "
                                 f"{size}, 3); got {value.dtype} {tuple(value.shape)}")
        out[key] = value[:, -steps:].to(device)
    return out
