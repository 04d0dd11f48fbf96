"""Cotraining strategies as hooks on the one :class:`~cotrainctl.train.trainer.Trainer`.

A strategy decides three things, and nothing else:

* ``domain_code`` — what domain code (if any) conditions the denoiser for a training batch;
* ``regularizer`` — an extra loss term on the observation embeddings of the batch;
* ``after_step`` — work after the policy's optimizer step (the adversary's own update).

``vanilla`` does none of them, ``one_hot`` conditions on the domain, ``cfg`` does so with the
code dropped at random, ``mmd`` adds λ·MMD²(target, sim) of the embeddings, ``adversarial``
trains a discriminator on the embeddings and adds −λ·BCE to the policy's loss.

Each is registered once, with its recipe-facing facts (domain code, guidance, which λ it
takes), in :data:`cotrainctl.policy.config.STRATEGIES`; a new strategy is a subclass of
:class:`Strategy` plus one :class:`~cotrainctl.policy.config.StrategyInfo` entry.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from cotrainctl.policy.base import Policy
from cotrainctl.policy.config import SIM_DOMAIN, STRATEGIES, TARGET_DOMAIN, StrategyConfig
from cotrainctl.registry import load_path
from cotrainctl.train.state import load_optimizer_state, optimizer_state


class Strategy:
    """Vanilla cotraining: plain mixing, no domain code, no extra loss."""

    def __init__(self, config: StrategyConfig, policy: Policy) -> None:
        self.config = config
        self.policy = policy

    def domain_code(self, domains: torch.Tensor, generator: torch.Generator | None
                    ) -> torch.Tensor | None:
        """The conditioning code of a training batch (None when the policy uses none)."""
        return self.policy.domain_code(domains)

    def regularizer(self, embedding: torch.Tensor, domains: torch.Tensor) -> torch.Tensor:
        """Extra loss on the batch's observation embeddings (a zero scalar here)."""
        return embedding.new_zeros(())

    def after_step(self, embedding: torch.Tensor, domains: torch.Tensor) -> dict[str, float]:
        """Work after the policy update; returns scalars to log."""
        return {}

    def to(self, device: torch.device | str) -> Strategy:
        return self

    def state(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Checkpoint state: tensors (for safetensors) and plain data (for JSON)."""
        return {}, {}

    def load_state(self, tensors: dict[str, torch.Tensor], data: dict[str, Any]) -> None:
        """Restore what :meth:`state` returned."""


class OneHotStrategy(Strategy):
    """Condition the denoiser on the sample's domain; the target code at inference."""


class CfgStrategy(Strategy):
    """One-hot conditioning with the code dropped with probability ``cfg_drop_prob``."""

    def domain_code(self, domains: torch.Tensor, generator: torch.Generator | None
                    ) -> torch.Tensor | None:
        drop = torch.rand(domains.shape, generator=generator) < self.config.cfg_drop_prob
        return self.policy.domain_code(domains, drop=drop.to(domains.device))


def rbf_mmd2(x: torch.Tensor, y: torch.Tensor, bandwidths: tuple[float, ...]) -> torch.Tensor:
    """Biased (V-statistic) squared MMD between samples ``x`` and ``y`` with a sum of RBF kernels.

    The kernel widths are ``bandwidths`` × the mean pairwise squared distance of the pooled
    samples (detached), so the kernel adapts to the embedding's scale. Identical samples give
    exactly 0.
    """
    pooled = torch.cat([x, y]).float()
    distances = torch.cdist(pooled, pooled).pow(2)
    base = distances.detach().sum() / max(1, pooled.shape[0] ** 2 - pooled.shape[0])
    base = torch.clamp(base, min=1e-8)
    kernel = torch.stack([torch.exp(-distances / (base * b)) for b in bandwidths]).sum(dim=0)
    n = x.shape[0]
    k_xx, k_yy, k_xy = kernel[:n, :n], kernel[n:, n:], kernel[:n, n:]
    return torch.clamp(k_xx.mean() + k_yy.mean() - 2 * k_xy.mean(), min=0.0)


class MmdStrategy(Strategy):
    """Add λ·MMD² between the target and sim embeddings of each batch."""

    def regularizer(self, embedding: torch.Tensor, domains: torch.Tensor) -> torch.Tensor:
        target = embedding[domains == TARGET_DOMAIN]
        sim = embedding[domains == SIM_DOMAIN]
        if len(target) == 0 or len(sim) == 0:
            return embedding.new_zeros(())
        return self.config.mmd_lambda * rbf_mmd2(target, sim, self.config.mmd_bandwidths)


class AdversarialStrategy(Strategy):
    """A discriminator learns target vs sim from the embedding; the policy minimises −λ·BCE.

    Updates alternate: the policy's step uses the current discriminator, then the
    discriminator takes one step on the (detached) embeddings of the same batch.
    """

    def __init__(self, config: StrategyConfig, policy: Policy) -> None:
        super().__init__(config, policy)
        layers: list[nn.Module] = []
        width = policy.config.embedding_dim
        for hidden in config.discriminator_hidden:
            layers += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        layers.append(nn.Linear(width, 1))
        self.discriminator = nn.Sequential(*layers)
        self.optimizer = torch.optim.AdamW(self.discriminator.parameters(),
                                           lr=config.discriminator_lr, betas=(0.5, 0.999))

    def to(self, device: torch.device | str) -> Strategy:
        self.discriminator.to(device)
        return self

    def bce(self, embedding: torch.Tensor, domains: torch.Tensor) -> torch.Tensor:
        """Discriminator BCE; label 1 = sim."""
        logits = self.discriminator(embedding.float()).squeeze(-1)
        return F.binary_cross_entropy_with_logits(logits, (domains == SIM_DOMAIN).float())

    def regularizer(self, embedding: torch.Tensor, domains: torch.Tensor) -> torch.Tensor:
        if torch.unique(domains).numel() < 2:
            return embedding.new_zeros(())
        self.discriminator.requires_grad_(False)
        try:
            return -self.config.adversarial_lambda * self.bce(embedding, domains)
        finally:
            self.discriminator.requires_grad_(True)

    def after_step(self, embedding: torch.Tensor, domains: torch.Tensor) -> dict[str, float]:
        if torch.unique(domains).numel() < 2:
            return {}
        loss = self.bce(embedding.detach(), domains)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"discriminator_bce": float(loss.detach())}

    def state(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        tensors = {f"discriminator.{k}": v for k, v in self.discriminator.state_dict().items()}
        opt_tensors, groups = optimizer_state(self.optimizer)
        tensors.update({f"discriminator_optimizer.{k}": v for k, v in opt_tensors.items()})
        return tensors, {"optimizer_groups": groups}

    def load_state(self, tensors: dict[str, torch.Tensor], data: dict[str, Any]) -> None:
        self.discriminator.load_state_dict(_with_prefix(tensors, "discriminator."))
        load_optimizer_state(self.optimizer, _with_prefix(tensors, "discriminator_optimizer."),
                             data["optimizer_groups"])


def _with_prefix(tensors: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k.removeprefix(prefix): v for k, v in tensors.items() if k.startswith(prefix)}


def make_strategy(policy: Policy) -> Strategy:
    """The strategy the policy's config names, from the registry
    (:data:`cotrainctl.policy.config.STRATEGIES`, whose entries name these classes)."""
    config = policy.config.strategy
    if config.name not in STRATEGIES:
        raise ValueError(f"strategy.name must be one of {', '.join(STRATEGIES)}; "
                         f"got {config.name!r}")
    cls = load_path(STRATEGIES.get(config.name).implementation)
    if not (isinstance(cls, type) and issubclass(cls, Strategy)):
        raise TypeError(f"cotraining strategy '{config.name}': "
                        f"{STRATEGIES.get(config.name).implementation} is not a Strategy subclass")
    return cls(config, policy)
