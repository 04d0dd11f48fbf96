"""ACT: the action chunking transformer with a conditional VAE (Zhao et al. 2023).

Written from the paper's description and LeRobot's layout of it:

* **Observation tokens.** Each camera image (cropped and scaled as for the diffusion policy)
  goes through one ResNet18 trunk shared by the cameras (:mod:`cotrainctl.policy.vision`:
  GroupNorm instead of BatchNorm, not pretrained — nothing is downloaded), a 1×1 convolution
  to ``dim_model`` channels, and becomes one token per feature-map cell with a 2-D sinusoidal
  position (plus a learned embedding per camera and observation step, so that the cameras
  are told apart). The pusher pose and goal make one token, the slider pose (``state``
  observations: x, y normalized, θ as cos θ, sin θ) another.
* **Latent.** In training a transformer encoder over [CLS, pusher pose and goal, the
  normalized action chunk] (fixed 1-D sinusoidal positions) gives the mean and log-variance
  of a ``latent_dim`` Gaussian; a reparameterized sample becomes one more encoder token. At
  inference the latent is the prior's mean, zero, so a prediction is deterministic.
* **Encoder-decoder.** A DETR-style transformer (post-norm; positions added to queries and
  keys in every layer): the encoder runs over [latent, domain code (``one_hot``), observation
  tokens]; the decoder's ``horizon`` learned queries cross-attend to it, and a linear head
  gives the normalized action chunk.
* **Loss.** L1 between the predicted and recorded normalized chunk plus ``kl_weight`` (β = 10
  in the paper and LeRobot) × KL(posterior ‖ N(0, I)), summed over the latent dimensions.

The platform's contract (:class:`cotrainctl.policy.base.Policy`) maps onto ACT as: ``embed``
= the flattened observation tokens, ``conditioning`` = those plus the domain code,
``training_loss`` = the per-sample L1 + β·KL, ``sample`` = the decoded chunk with the latent
at zero. Temporal ensembling (the paper's optional per-step query with exponentially weighted
overlapping chunks) is not implemented: rollouts execute ``n_action_steps`` of each chunk.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from cotrainctl.data.normalizer import Normalizer
from cotrainctl.policy.base import PolicyMixin
from cotrainctl.policy.config import ACT_STRATEGIES, TARGET_DOMAIN, ActConfig
from cotrainctl.policy.vision import ResNet18Trunk, center_crop, random_crop

Batch = Mapping[str, torch.Tensor]


def sinusoidal_1d(length: int, dim: int) -> torch.Tensor:
    """The transformer's fixed position code ``(length, dim)``: sin on even, cos on odd dims."""
    position = torch.arange(length, dtype=torch.float32)[:, None]
    index = torch.arange(dim)
    angle = position / (10000.0 ** (2 * (index // 2) / dim)).float()
    return torch.where(index % 2 == 0, torch.sin(angle), torch.cos(angle))


def sinusoidal_2d(height: int, width: int, dim: int) -> torch.Tensor:
    """DETR's 2-D position code of a feature map, ``(height·width, dim)``: the first half of
    the channels encodes the row, the second the column (normalized to (0, 2π])."""
    half_y = dim // 2
    half_x = dim - half_y

    def axis(size: int, channels: int) -> torch.Tensor:
        coord = torch.arange(1, size + 1, dtype=torch.float32) / size * 2 * math.pi
        index = torch.arange(channels)
        angle = coord[:, None] / (10000.0 ** (2 * (index // 2) / channels)).float()
        return torch.where(index % 2 == 0, torch.sin(angle), torch.cos(angle))

    rows = axis(height, half_y)[:, None, :].expand(height, width, half_y)
    cols = axis(width, half_x)[None, :, :].expand(height, width, half_x)
    return torch.cat([rows, cols], dim=-1).reshape(height * width, dim)


class EncoderLayer(nn.Module):
    """Post-norm self-attention layer with the position added to queries and keys."""

    def __init__(self, dim: int, heads: int, feedforward: int, dropout: float) -> None:
        super().__init__()
        self.attention = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.linear1 = nn.Linear(dim, feedforward)
        self.linear2 = nn.Linear(feedforward, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.dropout = nn.Dropout(dropout)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        q = k = x + pos
        x = self.norm1(x + self.dropout1(self.attention(q, k, x, need_weights=False)[0]))
        ff = self.linear2(self.dropout(F.relu(self.linear1(x))))
        return self.norm2(x + self.dropout2(ff))


class DecoderLayer(nn.Module):
    """Post-norm decoder layer: self-attention over the queries, cross-attention to memory."""

    def __init__(self, dim: int, heads: int, feedforward: int, dropout: float) -> None:
        super().__init__()
        self.self_attention = nn.MultiheadAttention(dim, heads, dropout=dropout,
                                                    batch_first=True)
        self.cross_attention = nn.MultiheadAttention(dim, heads, dropout=dropout,
                                                     batch_first=True)
        self.linear1 = nn.Linear(dim, feedforward)
        self.linear2 = nn.Linear(feedforward, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.norm3 = nn.LayerNorm(dim)
        self.dropout = nn.Dropout(dropout)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)
        self.dropout3 = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, query_pos: torch.Tensor,
                memory_pos: torch.Tensor) -> torch.Tensor:
        q = k = x + query_pos
        x = self.norm1(x + self.dropout1(self.self_attention(q, k, x, need_weights=False)[0]))
        attended = self.cross_attention(x + query_pos, memory + memory_pos, memory,
                                        need_weights=False)[0]
        x = self.norm2(x + self.dropout2(attended))
        ff = self.linear2(self.dropout(F.relu(self.linear1(x))))
        return self.norm3(x + self.dropout3(ff))


class Encoder(nn.Module):
    """A stack of :class:`EncoderLayer` (post-norm: no final norm, as in LeRobot)."""

    def __init__(self, layers: int, dim: int, heads: int, feedforward: int, dropout: float
                 ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(dim, heads, feedforward, dropout)
                                    for _ in range(layers))

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x, pos)
        return x


class Decoder(nn.Module):
    """A stack of :class:`DecoderLayer` with a final LayerNorm."""

    def __init__(self, layers: int, dim: int, heads: int, feedforward: int, dropout: float
                 ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(dim, heads, feedforward, dropout)
                                    for _ in range(layers))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, query_pos: torch.Tensor,
                memory_pos: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x, memory, query_pos, memory_pos)
        return self.norm(x)


class ActPolicy(PolicyMixin, nn.Module):
    """ACT from pixels or low-dimensional state, with optional one-hot domain conditioning.

    The domain code, the conditioning (observation tokens plus the code), the observation
    tensors, ``predict_action`` and ``encode_observations`` are
    :class:`~cotrainctl.policy.base.PolicyMixin`'s.

    Args:
        config: architecture, horizons and strategy (:class:`ActConfig`).
        normalizer: min/max stats of ``state``, ``target``, ``action`` (and ``slider_state``).
    """

    name = "act"
    config_class = ActConfig
    strategies = ACT_STRATEGIES
    #: buffers (fixed position codes, not saved in the weights)
    image_pos: torch.Tensor
    vae_pos: torch.Tensor

    def __init__(self, config: ActConfig, normalizer: Normalizer) -> None:
        super().__init__()
        self._init_policy(config, normalizer)
        d, c = config.dim_model, config
        robot_dim = c.state_dim + c.target_dim
        # observation tokens
        self.robot_proj = nn.Linear(robot_dim, d)
        self.slider_proj = nn.Linear(c.slider_dim + 1, d) if c.uses_state else None
        self.backbone = ResNet18Trunk(c.resnet_width) if c.cameras else None
        self.feature_proj = (nn.Conv2d(self.backbone.out_channels, d, 1)
                             if self.backbone is not None else None)
        if self.backbone is not None:
            for param in self.backbone.parameters():
                if param.ndim == 4:
                    param.data = param.data.contiguous(memory_format=torch.channels_last)
        side = c.feature_side
        self.register_buffer("image_pos", sinusoidal_2d(side, side, d) if c.cameras
                             else torch.zeros(0, d), persistent=False)
        self.camera_embed = (nn.Parameter(0.02 * torch.randn(c.n_obs_steps, len(c.cameras), d))
                             if c.cameras else None)
        lowdim_tokens = 1 + int(c.uses_state)
        self.lowdim_pos = nn.Embedding(c.n_obs_steps * lowdim_tokens, d)
        # prefix tokens: the latent and (one_hot) the domain code
        self.latent_proj = nn.Linear(c.latent_dim, d)
        self.domain_proj = nn.Linear(2, d) if c.domain_code_dim else None
        self.prefix_pos = nn.Embedding(1 + int(c.domain_code_dim > 0), d)
        # the CVAE's posterior encoder over [CLS, pusher pose + goal, action chunk]
        self.vae_cls = nn.Embedding(1, d)
        self.vae_robot_proj = nn.Linear(robot_dim, d)
        self.vae_action_proj = nn.Linear(c.action_dim, d)
        self.register_buffer("vae_pos", sinusoidal_1d(c.horizon + 2, d), persistent=False)
        self.vae_encoder = Encoder(c.n_vae_encoder_layers, d, c.n_heads, c.dim_feedforward,
                                   c.dropout)
        self.latent_head = nn.Linear(d, 2 * c.latent_dim)
        # the encoder-decoder
        self.encoder = Encoder(c.n_encoder_layers, d, c.n_heads, c.dim_feedforward, c.dropout)
        self.decoder = Decoder(c.n_decoder_layers, d, c.n_heads, c.dim_feedforward, c.dropout)
        self.query_pos = nn.Embedding(c.horizon, d)
        self.action_head = nn.Linear(d, c.action_dim)
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        """Xavier-uniform for every transformer matrix (DETR's and LeRobot's initialisation)."""
        for module in (self.encoder, self.decoder, self.vae_encoder):
            for param in module.parameters():
                if param.dim() > 1:
                    nn.init.xavier_uniform_(param)

    # -- observation tokens ------------------------------------------------------------------
    def _images(self, images: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """uint8 ``(N, H, W, 3)`` → cropped float ``(N, 3, c, c)`` in [-1, 1]."""
        x = images.permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0)
        size = self.config.crop_size
        x = random_crop(x, size, generator) if self.training else center_crop(x, size)
        return x.contiguous(memory_format=torch.channels_last)

    def _robot(self, obs: Batch, steps: slice) -> torch.Tensor:
        """Normalized pusher pose and goal ``(B, T, 6)``."""
        return torch.cat([self.norm.normalize("state", obs["state"][:, steps].float()),
                          self.norm.normalize("target", obs["target"][:, steps].float())], -1)

    def _tokens(self, obs: Batch, generator: torch.Generator | None) -> torch.Tensor:
        """Observation tokens ``(B, n_obs_steps · tokens_per_step, dim_model)``, step-major:
        pusher pose and goal, slider pose (state), then every camera's feature-map cells."""
        c, steps = self.config, self.n_obs_steps
        batch = obs["state"].shape[0]
        window = slice(0, steps)
        parts = [self.robot_proj(self._robot(obs, window))[:, :, None]]
        if self.slider_proj is not None:
            slider = self._slider_features(obs["slider_state"][:, window].float())
            parts.append(self.slider_proj(slider)[:, :, None])
        if self.backbone is not None and self.feature_proj is not None \
                and self.camera_embed is not None:
            cells = c.feature_side ** 2
            for index, camera in enumerate(c.cameras):
                images = obs[camera][:, window]
                flat = images.reshape(batch * steps, *images.shape[2:])
                features = self.feature_proj(self.backbone(self._images(flat, generator)))
                tokens = features.flatten(2).transpose(1, 2).reshape(batch, steps, cells, -1)
                parts.append(tokens + self.camera_embed[None, :, index, None, :])
        return torch.cat(parts, dim=2).reshape(batch, steps * c.tokens_per_step, -1)

    def _observation_pos(self) -> torch.Tensor:
        """Positions of the observation tokens ``(n_obs_steps · tokens_per_step, dim_model)``."""
        c = self.config
        lowdim = self.lowdim_pos.weight.reshape(c.n_obs_steps, -1, c.dim_model)
        images = self.image_pos.repeat(len(c.cameras), 1)[None].expand(c.n_obs_steps, -1, -1)
        return torch.cat([lowdim, images], dim=1).reshape(-1, c.dim_model)

    def embed(self, obs: Batch, generator: torch.Generator | None = None) -> torch.Tensor:
        """The observation tokens, flattened: ``(B, embedding_dim)``."""
        tokens = self._tokens(obs, generator)
        return tokens.reshape(tokens.shape[0], -1)

    # -- the CVAE and the transformer ----------------------------------------------------------
    def posterior(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-variance ``(B, latent_dim)`` of the latent given the action chunk."""
        robot = self._robot(batch, slice(self.n_obs_steps - 1, self.n_obs_steps))
        actions = self.norm.normalize("action", batch["action"].float())
        cls = self.vae_cls.weight[None].expand(actions.shape[0], -1, -1)
        tokens = torch.cat([cls, self.vae_robot_proj(robot), self.vae_action_proj(actions)], 1)
        encoded = self.vae_encoder(tokens, self.vae_pos[: tokens.shape[1]].to(tokens.dtype))
        mean, log_var = self.latent_head(encoded[:, 0]).chunk(2, dim=-1)
        return mean, log_var

    def decode(self, cond: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        """Decoder features ``(B, horizon, dim_model)`` for a conditioning and a latent."""
        c = self.config
        batch = cond.shape[0]
        observation = cond[:, : c.embedding_dim].reshape(batch, -1, c.dim_model)
        prefix = [self.latent_proj(latent.to(cond.dtype))[:, None]]
        if self.domain_proj is not None:
            prefix.append(self.domain_proj(cond[:, c.embedding_dim:])[:, None])
        tokens = torch.cat([*prefix, observation], dim=1)
        pos = torch.cat([self.prefix_pos.weight, self._observation_pos()]).to(tokens.dtype)
        memory = self.encoder(tokens, pos[None])
        queries = torch.zeros(batch, c.horizon, c.dim_model, device=cond.device,
                              dtype=tokens.dtype)
        return self.decoder(queries, memory, self.query_pos.weight[None].to(tokens.dtype),
                            pos[None])

    # -- training ------------------------------------------------------------------------------
    def loss_terms(self, batch: Batch, cond: torch.Tensor, generator: torch.Generator | None
                   ) -> dict[str, torch.Tensor]:
        """Per-sample terms ``(B,)``: ``l1``, ``kl`` and ``loss`` = l1 + kl_weight · kl.

        The latent is drawn from the posterior with ``generator`` (CPU noise), in training and
        in evaluation alike, so that the held-out ``test_loss`` is the training objective.
        """
        c = self.config
        batch_size = cond.shape[0]
        if c.use_vae:
            mean, log_var = self.posterior(batch)
            noise = torch.randn(mean.shape, generator=generator, device="cpu").to(mean.device)
            latent = mean + torch.exp(0.5 * log_var) * noise
            kl = (-0.5 * (1 + log_var - mean.pow(2) - log_var.exp())).sum(-1)
        else:
            latent = cond.new_zeros(batch_size, c.latent_dim)
            kl = cond.new_zeros(batch_size)
        predicted = self.action_head(self.decode(cond, latent))
        target = self.norm.normalize("action", batch["action"].float())
        l1 = F.l1_loss(predicted.float(), target, reduction="none").mean(dim=(1, 2))
        kl = kl.float()
        return {"loss": l1 + c.kl_weight * kl, "l1": l1, "kl": kl}

    def training_loss(self, batch: Batch, cond: torch.Tensor, generator: torch.Generator | None
                      ) -> torch.Tensor:
        """The platform's per-sample training loss hook: L1 + β·KL ``(B,)``."""
        return self.loss_terms(batch, cond, generator)["loss"]

    # -- inference -----------------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, cond: torch.Tensor, *, uncond: torch.Tensor | None = None,
               cfg_weight: float = 0.0, generator: torch.Generator | None = None,
               ) -> torch.Tensor:
        """Normalized action chunks ``(B, horizon, action_dim)`` with the latent at the prior's
        mean (deterministic: ``uncond``, ``cfg_weight`` and ``generator`` are not used)."""
        latent = cond.new_zeros(cond.shape[0], self.config.latent_dim)
        return self.action_head(self.decode(cond, latent))

    def _inference_conditioning(self, obs: Mapping[str, np.ndarray | torch.Tensor]
                                ) -> tuple[torch.Tensor, None]:
        embedding = self.embed(self.to_tensors(obs))
        target = torch.full((embedding.shape[0],), TARGET_DOMAIN, device=embedding.device)
        return self.conditioning(embedding, self.domain_code(target)), None

    @torch.no_grad()
    def final_activation(self, obs: Mapping[str, np.ndarray], *, cfg_weight: float | None = None,
                         generator: torch.Generator | None = None) -> torch.Tensor:
        """The decoder's output before the action head, ``(B, horizon · dim_model)``."""
        with self.evaluating():
            cond, _ = self._inference_conditioning(obs)
            latent = cond.new_zeros(cond.shape[0], self.config.latent_dim)
            return self.decode(cond, latent).reshape(cond.shape[0], -1)

