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
    loss = policy.training_loss(batch, cond, generator)      # (B,) per-sample training loss

``training_loss`` is the per-sample training objective, whatever it is: the diffusion policy's
denoising ε-MSE, ACT's L1 + β·KL. The offline metrics call it on the held-out target windows
(``test_loss``) and call ``sample`` for the action error.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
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

    def training_loss(self, batch: Mapping[str, Any], cond: Any, generator: Any) -> Any:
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


class PolicyMixin:
    """The :class:`Policy` members every built-in class computes alike, mixed into an
    ``nn.Module`` before it (``class P(PolicyMixin, nn.Module)``) whose ``__init__`` calls
    :meth:`_init_policy` and which defines ``embed``, ``sample`` and
    ``_inference_conditioning``.

    The domain code is one-hot over the two domains (target = (1, 0), sim = (0, 1); a dropped
    row is (0, 0)) and is appended to the embedding; a strategy without one leaves the
    embedding as it is. Imports torch only when called.
    """

    config: Any
    norm: Any
    training: bool

    def _init_policy(self, config: Any, normalizer: Normalizer) -> None:
        """Set the contract's attributes: the validated ``config``, the ``normalizer``, the
        horizons and ``norm`` (the normalizer's statistics as buffers of the module). Called
        by ``__init__`` right after ``nn.Module.__init__``."""
        from cotrainctl.policy.model import TensorNormalizer, normalized_fields

        self.config = config.validate()
        self.normalizer = normalizer
        self.n_obs_steps = config.n_obs_steps
        self.n_action_steps = config.n_action_steps
        self.horizon = config.horizon
        self.norm = TensorNormalizer(normalizer, normalized_fields(config))

    @property
    def device(self) -> Any:
        """The device of the weights."""
        return next(self.parameters()).device  # type: ignore[attr-defined]

    def domain_code(self, domains: Any, drop: Any = None) -> Any:
        """One-hot domain codes ``(B, 2)`` (rows zeroed where ``drop``), or None if unused."""
        from torch.nn import functional as F

        if self.config.domain_code_dim == 0:
            return None
        code = F.one_hot(domains.long(), 2).float()
        if drop is not None:
            code = code * (~drop).float()[:, None]
        return code

    def conditioning(self, embedding: Any, code: Any) -> Any:
        """What the loss and the sampler condition on: the embedding plus the domain code, if
        the strategy uses one.

        Raises:
            ValueError: the strategy uses a domain code and ``code`` is None.
        """
        import torch

        if self.config.domain_code_dim == 0:
            return embedding
        if code is None:
            raise ValueError(f"strategy {self.config.strategy.name!r} conditions on a domain "
                             "code but none was given")
        return torch.cat([embedding, code.to(embedding.dtype)], dim=-1)

    def _slider_features(self, slider: Any) -> Any:
        """Slider pose ``(..., 3)`` → normalized x, y and cos θ, sin θ ``(..., 4)``."""
        import torch

        xy = self.norm.normalize("slider_state", slider)[..., :2]
        theta = slider[..., 2:3]
        return torch.cat([xy, torch.cos(theta), torch.sin(theta)], dim=-1)

    def to_tensors(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        """Numpy observations → tensors on the model's device (validating the shapes)."""
        return observation_tensors(self.config, obs, self.device)

    @contextmanager
    def evaluating(self) -> Iterator[None]:
        """Evaluation mode (centre crops, no dropout) inside, each module's previous mode after.

        A policy whose every module is already in evaluation mode (a loaded checkpoint during
        rollouts) is left as it is: switching each module's flag twice per call cost a rollout
        about 5 % of its time."""
        modules = list(self.modules())  # type: ignore[attr-defined]
        before = [module.training for module in modules]
        if not any(before):
            yield
            return
        self.eval()  # type: ignore[attr-defined]
        try:
            yield
        finally:
            # pre-order: a module's train() sets its subtree, its descendants' own calls follow
            for module, mode in zip(modules, before, strict=True):
                module.train(mode)

    def predict_action(self, obs: Mapping[str, np.ndarray], *, cfg_weight: float | None = None,
                       generator: Any = None) -> np.ndarray:
        """Full predicted action chunks ``(B, horizon, 2)`` in world units, sampled in
        evaluation mode with the target-domain conditioning (``_inference_conditioning``).

        Args:
            obs: ``state`` (B, To, 3), ``target`` (B, To, 3), each camera (B, To, H, W, 3) uint8
                (pixel policies) or ``slider_state`` (B, To, 3) (state policies).
            cfg_weight: guidance weight w (``cfg`` policies; default: the config's); a class
                without guidance (ACT) ignores it.
            generator: CPU generator of the sampling noise (reproducible sampling); ACT, whose
                latent is the prior's mean, draws none.
        """
        import torch

        with torch.no_grad(), self.evaluating():
            cond, uncond = self._inference_conditioning(obs)  # type: ignore[attr-defined]
            weight = self.config.strategy.cfg_weight if cfg_weight is None else float(cfg_weight)
            normalized = self.sample(cond, uncond=uncond,  # type: ignore[attr-defined]
                                     cfg_weight=weight, generator=generator)
            return self.norm.unnormalize("action", normalized).cpu().numpy().astype(np.float32)

    def encode_observations(self, obs: Mapping[str, Any]) -> Any:
        """Observation embedding ``(B, embedding_dim)`` in evaluation mode, without gradients."""
        import torch

        with torch.no_grad(), self.evaluating():
            return self.embed(self.to_tensors(obs))  # type: ignore[attr-defined]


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
