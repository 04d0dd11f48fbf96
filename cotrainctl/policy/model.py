"""The diffusion policy: observation encoder, temporal U-Net, DDPM training and DDIM sampling.

Observations (batch × obs-horizon): ``state`` and ``target`` poses in world units and one uint8
HWC image per camera. Poses are min/max normalized; images are cropped (random in training,
centre in evaluation) and scaled to [-1, 1]. The embedding concatenates, per observation step,
the spatial-softmax keypoints of every camera and the normalized poses. A policy with
``observations: state`` has no cameras and observes ``slider_state`` instead: its x, y min/max
normalized and its angle as (cos θ, sin θ), so that θ = ±π are one pose.

With the ``one_hot`` and ``cfg`` strategies a 2-dim domain code (target = (1, 0), sim = (0, 1))
is appended to the conditioning; CFG's unconditional branch uses (0, 0). At inference the
target code is used, and CFG combines ε = (1 + w)·ε(c) − w·ε(∅).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn
from torch.nn import functional as F

from cotrainctl.data.normalizer import Normalizer
from cotrainctl.policy import tuning
from cotrainctl.policy.base import PolicyMixin
from cotrainctl.policy.config import TARGET_DOMAIN, PolicyConfig
from cotrainctl.policy.unet import ConditionalUnet1D
from cotrainctl.policy.vision import CameraEncoder, center_crop_hwc, random_crop_hwc

LOWDIM_OBS: tuple[str, ...] = ("state", "target")
NORMALIZED_FIELDS: tuple[str, ...] = ("state", "target", "action")


def normalized_fields(config: Any) -> tuple[str, ...]:
    """The fields a policy's normalizer must cover (``slider_state`` for state policies)."""
    return (*NORMALIZED_FIELDS, "slider_state") if config.uses_state else NORMALIZED_FIELDS

Batch = Mapping[str, torch.Tensor]


class TensorNormalizer(nn.Module):
    """:class:`Normalizer` as buffers, so that it moves with the model and sits in its weights."""

    def __init__(self, normalizer: Normalizer, fields: tuple[str, ...] = NORMALIZED_FIELDS
                 ) -> None:
        super().__init__()
        self.fields = fields
        for key in fields:
            scale, offset = normalizer.stats[key].scale_offset()
            self.register_buffer(f"{key}_scale", torch.from_numpy(scale))
            self.register_buffer(f"{key}_offset", torch.from_numpy(offset))

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return x * getattr(self, f"{key}_scale") + getattr(self, f"{key}_offset")

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return (x - getattr(self, f"{key}_offset")) / getattr(self, f"{key}_scale")


class DiffusionPolicy(PolicyMixin, nn.Module):
    """Diffusion Policy from pixels or low-dimensional state, with optional domain conditioning.

    The domain code, the conditioning, the observation tensors, ``predict_action`` and
    ``encode_observations`` are :class:`~cotrainctl.policy.base.PolicyMixin`'s.

    Args:
        config: architecture, horizons, schedule and strategy.
        normalizer: min/max stats of ``state``, ``target`` and ``action`` (all training data).
    """

    def __init__(self, config: PolicyConfig, normalizer: Normalizer) -> None:
        super().__init__()
        self._init_policy(config, normalizer)
        # each trunk stage runs NHWC until :meth:`tune` measures which format is faster
        self.cameras = nn.ModuleDict({name: CameraEncoder(config.resnet_width, config.keypoints)
                                      for name in config.cameras})
        self.unet = ConditionalUnet1D(config.action_dim, config.global_cond_dim,
                                      config.diffusion_step_embed_dim, config.down_dims,
                                      config.kernel_size, config.n_groups)
        schedule = {"num_train_timesteps": config.num_train_timesteps,
                    "beta_schedule": config.beta_schedule, "clip_sample": config.clip_sample,
                    "prediction_type": "epsilon"}
        self.train_scheduler: Any = DDPMScheduler(**schedule)
        self.sample_scheduler: Any = DDIMScheduler(**schedule, set_alpha_to_one=True, steps_offset=0)

    # -- observations ----------------------------------------------------------------------
    def _images(self, images: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """uint8 ``(N, H, W, 3)`` → cropped float ``(N, 3, c, c)`` in [-1, 1] (NHWC in memory).

        The whole batch is cropped in one gather while still uint8 (a quarter of the bytes),
        then scaled: the same numbers as scaling first.
        """
        size = self.config.crop_size
        crops = (random_crop_hwc(images, size, generator) if self.training
                 else center_crop_hwc(images, size))
        return crops.permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0)

    def embed(self, obs: Batch, generator: torch.Generator | None = None) -> torch.Tensor:
        """Observation embedding ``(B, embedding_dim)`` from tensors with an obs-horizon axis."""
        steps = self.n_obs_steps
        batch = obs["state"].shape[0]
        parts = []
        for name, encoder in self.cameras.items():
            images = obs[name][:, :steps]
            flat = images.reshape(batch * steps, *images.shape[2:])
            parts.append(encoder(self._images(flat, generator)).reshape(batch, steps, -1))
        for key in LOWDIM_OBS:
            parts.append(self.norm.normalize(key, obs[key][:, :steps].float()))
        if self.config.uses_state:
            parts.append(self._slider_features(obs["slider_state"][:, :steps].float()))
        return torch.cat(parts, dim=-1).reshape(batch, -1)

    # -- speed -----------------------------------------------------------------------------
    def sample_batch(self, batch_size: int) -> dict[str, torch.Tensor]:
        """Zero observations and actions of ``batch_size`` samples (shapes only; for tuning)."""
        config, device, steps = self.config, self.device, self.n_obs_steps
        dims = {"state": config.state_dim, "target": config.target_dim,
                "slider_state": config.slider_dim}
        batch = {key: torch.zeros(batch_size, steps, dims[key], device=device)
                 for key in config.lowdim_obs_keys}
        for name in config.cameras:
            batch[name] = torch.zeros(batch_size, steps, config.image_size, config.image_size, 3,
                                      dtype=torch.uint8, device=device)
        batch["action"] = torch.zeros(batch_size, self.horizon, config.action_dim, device=device)
        return batch

    def tune(self, batch_size: int, *, training: bool = True) -> dict[str, str]:
        """Pick the fastest memory format / kernel of every tunable layer for this batch size.

        Times forward + backward (``training``) or forward only (inference) per layer shape
        (:func:`cotrainctl.policy.tuning.tune`); the weights and the numbers the model computes
        are unchanged beyond float rounding. Returns the choices by layer name.
        """
        batch = self.sample_batch(batch_size)
        code_dim = self.config.domain_code_dim

        def forward() -> None:
            was_training = self.training
            self.train(training)
            try:
                embedding = self.embed(batch, torch.Generator().manual_seed(0))
                code = torch.zeros(batch_size, code_dim, device=embedding.device)
                cond = self.conditioning(embedding, code if code_dim else None)
                self.denoising_loss(batch, cond, torch.Generator().manual_seed(0))
            finally:
                self.train(was_training)

        return tuning.tune(self, forward, device=self.device, backward=training)

    # -- training --------------------------------------------------------------------------
    def denoising_loss(self, batch: Batch, cond: torch.Tensor, generator: torch.Generator | None
                       ) -> torch.Tensor:
        """Per-sample ε-prediction MSE ``(B,)`` at random diffusion steps."""
        actions = self.norm.normalize("action", batch["action"].float())
        noise = torch.randn(actions.shape, generator=generator, device="cpu").to(actions.device)
        steps = torch.randint(0, self.config.num_train_timesteps, (actions.shape[0],),
                              generator=generator).to(actions.device)
        noisy = self.train_scheduler.add_noise(actions, noise, steps)
        predicted = self.unet(noisy, steps, cond)
        return F.mse_loss(predicted.float(), noise, reduction="none").mean(dim=(1, 2))

    # -- inference -------------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, cond: torch.Tensor, *, uncond: torch.Tensor | None = None,
               cfg_weight: float = 0.0, generator: torch.Generator | None = None,
               ) -> torch.Tensor:
        """DDIM-denoise normalized action chunks ``(B, horizon, action_dim)``.

        With ``uncond`` and ``cfg_weight`` w > 0: ε = (1 + w)·ε(cond) − w·ε(uncond).
        """
        return self.denoise(cond, uncond=uncond, cfg_weight=cfg_weight, generator=generator)[0]

    @torch.no_grad()
    def denoise(self, cond: torch.Tensor, *, uncond: torch.Tensor | None = None,
                cfg_weight: float = 0.0, generator: torch.Generator | None = None,
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`sample`, also returning the U-Net's final activation at the last step."""
        shape = (cond.shape[0], self.horizon, self.config.action_dim)
        x = torch.randn(shape, generator=generator, device="cpu").to(cond.device)
        scheduler = self.sample_scheduler
        scheduler.set_timesteps(self.config.num_inference_steps)
        activation = torch.zeros(0)
        for t in scheduler.timesteps:
            steps = torch.full((shape[0],), int(t), device=cond.device, dtype=torch.long)
            if uncond is not None and cfg_weight != 0.0:
                both, act = self.unet(torch.cat([x, x]), torch.cat([steps, steps]),
                                      torch.cat([cond, uncond]), return_final_activation=True)
                eps_c, eps_u = both.chunk(2)
                eps = (1.0 + cfg_weight) * eps_c - cfg_weight * eps_u
                activation = act[: shape[0]]
            else:
                eps, activation = self.unet(x, steps, cond, return_final_activation=True)
            x = scheduler.step(eps, t, x).prev_sample
        return x, activation

    def _inference_conditioning(self, obs: Mapping[str, np.ndarray | torch.Tensor]
                                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        tensors = self.to_tensors(obs)
        embedding = self.embed(tensors)
        batch = embedding.shape[0]
        target = torch.full((batch,), TARGET_DOMAIN, device=embedding.device)
        cond = self.conditioning(embedding, self.domain_code(target))
        uncond = None
        if self.config.strategy.name == "cfg":
            null = self.domain_code(target, drop=torch.ones(batch, dtype=torch.bool,
                                                            device=embedding.device))
            uncond = self.conditioning(embedding, null)
        return cond, uncond

    @torch.no_grad()
    def final_activation(self, obs: Mapping[str, np.ndarray], *, cfg_weight: float | None = None,
                         generator: torch.Generator | None = None) -> torch.Tensor:
        """The U-Net's final activation at the last DDIM step, ``(B, down_dims[0]·horizon)``."""
        with self.evaluating():
            cond, uncond = self._inference_conditioning(obs)
            weight = self.config.strategy.cfg_weight if cfg_weight is None else float(cfg_weight)
            _, activation = self.denoise(cond, uncond=uncond, cfg_weight=weight,
                                         generator=generator)
            return activation
