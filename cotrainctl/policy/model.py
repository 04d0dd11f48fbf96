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

import warnings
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
    return (*NORMALIZED_FIELDS, "slider_state") if needs_slider_state(config) \
        else NORMALIZED_FIELDS


def needs_slider_state(config: Any) -> bool:
    """True when training reads the recorded slider pose: as an observation (``state``) or as
    the auxiliary loss's target. A registered policy class's config need declare neither."""
    return bool(config.uses_state or getattr(config, "uses_slider_aux", False))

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
        self.cameras = nn.ModuleDict({name: CameraEncoder(config.resnet_width, config.keypoints,
                                                          config.encoder)
                                      for name in config.cameras})
        #: the auxiliary slider-pose head (training only; ``slider_aux_weight`` > 0)
        self.slider_head = (nn.Linear(config.feature_dim_per_step, 4)
                            if config.uses_slider_aux else None)
        self.unet = ConditionalUnet1D(config.action_dim, config.global_cond_dim,
                                      config.diffusion_step_embed_dim, config.down_dims,
                                      config.kernel_size, config.n_groups)
        schedule = {"num_train_timesteps": config.num_train_timesteps,
                    "beta_schedule": config.beta_schedule, "clip_sample": config.clip_sample,
                    "prediction_type": "epsilon"}
        self.train_scheduler: Any = DDPMScheduler(**schedule)
        self.sample_scheduler: Any = DDIMScheduler(**schedule, set_alpha_to_one=True, steps_offset=0)
        self._fast_sampler: FastSampler | None = None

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

    def tune(self, batch_size: int, *, training: bool = True, **options: Any) -> dict[str, str]:
        """Pick the fastest memory format / kernel of every tunable layer for this batch size.

        Times forward + backward (``training``) or forward only (inference) per layer shape, or
        guesses, as ``$COTRAINCTL_TUNING`` says (:func:`cotrainctl.policy.tuning.tune`); the
        weights and the numbers the model computes are unchanged beyond float rounding.
        ``options`` go to :func:`~cotrainctl.policy.tuning.tune` (``mode``, ``budget_s``,
        ``progress``, …). Returns the choices by layer name.
        """
        batch = self.sample_batch(1)  # the layer shapes of one sample, scaled to batch_size
        code_dim = self.config.domain_code_dim

        def forward() -> None:
            was_training = self.training
            self.train(training)
            try:
                embedding = self.embed(batch, torch.Generator().manual_seed(0))
                code = torch.zeros(1, code_dim, device=embedding.device)
                cond = self.conditioning(embedding, code if code_dim else None)
                self.training_loss(batch, cond, torch.Generator().manual_seed(0))
            finally:
                self.train(was_training)

        return tuning.tune(self, forward, device=self.device, backward=training,
                           batch_scale=batch_size, **options)

    # -- training --------------------------------------------------------------------------
    def auxiliary_loss(self, embedding: torch.Tensor, batch: Batch) -> torch.Tensor:
        """``slider_aux_weight`` × the per-sample MSE ``(B,)`` of the slider pose predicted from
        each observation step's features (zeros without the head)."""
        if self.slider_head is None:
            return embedding.new_zeros(embedding.shape[0])
        steps = self.n_obs_steps
        features = embedding.reshape(embedding.shape[0], steps, -1)
        predicted = self.slider_head(features)
        recorded = self._slider_features(batch["slider_state"][:, :steps].float())
        error = F.mse_loss(predicted.float(), recorded, reduction="none").mean(dim=(1, 2))
        return self.config.slider_aux_weight * error

    def training_loss(self, batch: Batch, cond: torch.Tensor, generator: torch.Generator | None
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
        Computed by :class:`FastSampler` (the numbers of :meth:`denoise`, float rounding
        apart, at a fraction of its cost); :meth:`denoise` itself while ``torch.export`` or
        ``torch.compile`` traces the model.
        """
        if torch.compiler.is_exporting() or torch.compiler.is_compiling():
            return self.denoise(cond, uncond=uncond, cfg_weight=cfg_weight,
                                generator=generator)[0]
        if self._fast_sampler is None:
            self._fast_sampler = FastSampler(self)
        return self._fast_sampler.sample(cond, uncond=uncond, cfg_weight=cfg_weight,
                                         generator=generator)

    @torch.no_grad()
    def denoise(self, cond: torch.Tensor, *, uncond: torch.Tensor | None = None,
                cfg_weight: float = 0.0, generator: torch.Generator | None = None,
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`sample`, also returning the U-Net's final activation at the last step.

        The reference sampler: the U-Net module and diffusers' DDIM step, one call each per
        denoising step (:class:`FastSampler` must give its numbers).
        """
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


# -- the fast sampler ---------------------------------------------------------------------------

#: a convolution runs as one matrix product with a prepared (in·k, out) weight matrix when it
#: has at least this many inputs per output (in·k) and at most :data:`GEMM_MAX_ROWS` output
#: positions (batch × time); elsewhere PyTorch's kernel is faster (measured per layer shape at
#: batch 1, 8 and 64 on one CPU thread: docs/evaluation.md). At batch 1 both give the same bits
GEMM_MIN_INPUTS = 640
GEMM_MAX_ROWS = 64
#: a U-Net input shape is traced (:meth:`FastSampler._step_function`) at its this-many-th
#: sampling call with unchanged weights: rollouts make hundreds, the trainer's offline metrics
#: at most 4 per evaluation (256 windows, batch 64) of weights that change in between
TRACE_AFTER = 8


class _Conv:
    """One 1-D convolution of the fast sampler: the prepared matrix or PyTorch's kernel."""

    def __init__(self, layer: Any) -> None:
        self.layer = layer
        self.size, self.stride = layer.kernel_size[0], layer.stride[0]
        padding = layer.padding
        self.padding = int(padding[0]) if isinstance(padding, tuple) else 0
        self.weight = layer.weight.detach()  # detached views (the same storage) can be traced
        self.bias = None if layer.bias is None else layer.bias.detach()
        plain = (layer.groups == 1 and layer.dilation == (1,) and isinstance(padding, tuple)
                 and layer.padding_mode == "zeros")
        self.matrix = (tuning.conv1d_matrix(self.weight).contiguous()
                       if plain and layer.in_channels * self.size >= GEMM_MIN_INPUTS else None)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if self.matrix is not None:
            rows = x.shape[0] * ((x.shape[2] + 2 * self.padding - self.size) // self.stride + 1)
            if rows <= GEMM_MAX_ROWS:
                return tuning.matrix_conv1d(x, self.matrix, self.bias, self.size,
                                            self.stride, self.padding)
        layer = self.layer
        return F.conv1d(x, self.weight, self.bias, layer.stride, layer.padding)


class _ConvBlock:
    """Conv1d → GroupNorm → Mish of a :class:`~cotrainctl.policy.unet.Conv1dBlock`."""

    def __init__(self, block: Any) -> None:
        conv, norm, _ = block
        self.conv, self.groups, self.eps = _Conv(conv), norm.num_groups, norm.eps
        self.weight, self.bias = norm.weight.detach(), norm.bias.detach()

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        # torch.group_norm: F.group_norm's kernel without its Python checks
        return F.mish(torch.group_norm(self.conv(x), self.groups, self.weight, self.bias,
                                       self.eps, False))


class _Upsample:
    """A ``ConvTranspose1d`` of the U-Net, called with detached weights."""

    def __init__(self, layer: Any) -> None:
        self.layer = layer
        self.weight = layer.weight.detach()
        self.bias = None if layer.bias is None else layer.bias.detach()

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        layer = self.layer
        return F.conv_transpose1d(x, self.weight, self.bias, layer.stride, layer.padding,
                                  layer.output_padding, layer.groups, layer.dilation)


class _ResidualBlock:
    """A FiLM residual block; its FiLM output comes precomputed (:class:`FastSampler`)."""

    def __init__(self, block: Any) -> None:
        self.block1, self.block2 = _ConvBlock(block.block1), _ConvBlock(block.block2)
        self.residual = None if isinstance(block.residual, nn.Identity) else _Conv(block.residual)
        self.channels = block.out_channels

    def __call__(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        scale, bias = film.view(-1, 2, self.channels, 1).unbind(1)
        out = self.block2(scale * self.block1(x) + bias)
        return out + (x if self.residual is None else self.residual(x))


class FastSampler:
    """DDIM sampling of a :class:`DiffusionPolicy` in fewer, cheaper operations (inference).

    The numbers are :meth:`DiffusionPolicy.denoise`'s, float rounding apart (the equality is
    tested); what changes is how they are computed:

    * the FiLM inputs ``Mish([step embedding, conditioning])`` of every residual block and every
      denoising step are known before the first step: one matrix product (every block's FiLM
      layer side by side) over all steps replaces one linear layer per block and step, and the
      step encoder runs once;
    * the wide convolutions at the bottom of the U-Net (:data:`GEMM_MIN_INPUTS`) run as one
      matrix product with a weight matrix prepared once, in the layout the product reads
      fastest; the others call PyTorch's kernel directly;
    * the U-Net is walked with functional calls (no module call overhead), traced once a batch
      shape recurs (:meth:`_step_function`), and the DDIM update is diffusers' arithmetic on
      precomputed coefficients (the same tensors, the same operations: the same bits) instead
      of its per-step Python.

    The prepared matrices and coefficients are rebuilt when any weight changes (a new
    ``data_ptr`` or an in-place update: ``load_state_dict``, an optimizer or EMA step).
    """

    def __init__(self, policy: DiffusionPolicy) -> None:
        self.policy: Any = policy
        self._key: tuple[Any, ...] | None = None
        self._calls: dict[tuple[int, ...], int] = {}
        self._traced: dict[tuple[int, ...], Any] = {}

    def _weights_key(self) -> tuple[Any, ...]:
        params = tuple(self.policy.unet.parameters())
        return (self.policy.config.num_inference_steps,
                *((p.data_ptr(), p._version) for p in params))  # type: ignore[attr-defined]

    def _prepare(self) -> None:
        policy = self.policy
        unet: Any = policy.unet
        config = policy.config
        blocks: list[Any] = []
        self.down: list[tuple[_ResidualBlock, _ResidualBlock, _Conv | None]] = []
        for level in unet.down:
            res1, res2, downsample = level
            blocks += [res1, res2]
            self.down.append((_ResidualBlock(res1), _ResidualBlock(res2),
                              None if isinstance(downsample, nn.Identity) else _Conv(downsample)))
        self.mid = [_ResidualBlock(res) for res in unet.mid]
        blocks += list(unet.mid)
        self.up: list[tuple[_ResidualBlock, _ResidualBlock, _Upsample]] = []
        for level in unet.up:
            res1, res2, upsample = level
            blocks += [res1, res2]
            self.up.append((_ResidualBlock(res1), _ResidualBlock(res2), _Upsample(upsample)))
        self.final_block = _ConvBlock(unet.final_block)
        self.final_conv = _Conv(unet.final_conv)
        # every block's FiLM linear layer as one: the columns of block j are widths[j] wide
        linears = [block.film[1] for block in blocks]
        self.film_weight = torch.cat([lin.weight.detach() for lin in linears]).t().contiguous()
        self.film_bias = torch.cat([lin.bias.detach() for lin in linears])
        self.film_widths = [lin.out_features for lin in linears]
        # the DDIM schedule: timesteps, their step embeddings and diffusers' coefficients
        scheduler = policy.sample_scheduler
        scheduler.set_timesteps(config.num_inference_steps)
        self.timesteps = [int(t) for t in scheduler.timesteps]
        device = policy.device
        steps = torch.tensor(self.timesteps, dtype=torch.long, device=device)
        self.step_features = F.mish(unet.step_encoder(steps))  # (S, step_embed_dim)
        stride = scheduler.config.num_train_timesteps // scheduler.num_inference_steps
        self.coefficients: list[tuple[torch.Tensor, ...]] = []
        for t in self.timesteps:
            alpha = scheduler.alphas_cumprod[t]
            previous = (scheduler.alphas_cumprod[t - stride] if t - stride >= 0
                        else scheduler.final_alpha_cumprod)
            self.coefficients.append(tuple(c.to(device) for c in (
                (1 - alpha) ** 0.5, alpha ** 0.5, previous ** 0.5, (1 - previous - 0.0) ** 0.5)))
        self.clip = (float(scheduler.config.clip_sample_range)
                     if scheduler.config.clip_sample else None)
        self._calls.clear()
        self._traced.clear()

    def _films(self, cond: torch.Tensor) -> list[list[torch.Tensor]]:
        """The FiLM outputs ``[step][block] → (B, 2·channels)`` for conditioning ``cond``."""
        n_steps, batch = len(self.timesteps), cond.shape[0]
        inputs = torch.cat([self.step_features[:, None].expand(-1, batch, -1),
                            F.mish(cond)[None].expand(n_steps, -1, -1)], dim=-1)
        out = torch.addmm(self.film_bias, inputs.reshape(n_steps * batch, -1), self.film_weight)
        per_block = out.view(n_steps, batch, -1).split(self.film_widths, dim=-1)
        return [[block[i] for block in per_block] for i in range(n_steps)]

    def _step_function(self, x: torch.Tensor, films: list[torch.Tensor]) -> Any:
        """What computes ε for inputs shaped like ``x``: :meth:`_epsilon`, or its trace once
        this shape has been sampled :data:`TRACE_AFTER` times with the same weights.

        The trace replays the same ATen operations on the same tensors without the Python in
        between; it runs unoptimized (``torch.jit.optimized_execution(False)``: no fusion), so
        its numbers are :meth:`_epsilon`'s bit for bit (tested). A shape that cannot be traced
        keeps :meth:`_epsilon`.
        """
        shape = tuple(x.shape)
        traced = self._traced.get(shape)
        if traced is not None:
            return traced
        self._calls[shape] = calls = self._calls.get(shape, 0) + 1
        if calls < TRACE_AFTER:
            return self._epsilon
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # its deprecation and its notes on constants
                function = torch.jit.trace(self._epsilon_flat, (x, *films), check_trace=False)
        except Exception:  # noqa: BLE001 - an untraceable layer: stay with the Python walk
            function = None
        self._traced[shape] = traced = (self._epsilon if function is None else
                                        lambda x, films: function(x, *films))
        return traced

    def _epsilon_flat(self, x: torch.Tensor, *films: torch.Tensor) -> torch.Tensor:
        return self._epsilon(x, list(films))

    def _epsilon(self, x: torch.Tensor, films: list[torch.Tensor]) -> torch.Tensor:
        """:class:`~cotrainctl.policy.unet.ConditionalUnet1D`'s forward at one step."""
        h = x.transpose(1, 2)
        film = iter(films)
        skips = []
        for res1, res2, downsample in self.down:
            h = res2(res1(h, next(film)), next(film))
            skips.append(h)
            if downsample is not None:
                h = downsample(h)
        for res in self.mid:
            h = res(h, next(film))
        for res1, res2, upsample in self.up:
            h = torch.cat([h, skips.pop()], dim=1)
            h = upsample(res2(res1(h, next(film)), next(film)))
        return self.final_conv(self.final_block(h)).transpose(1, 2)

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, *, uncond: torch.Tensor | None = None,
               cfg_weight: float = 0.0, generator: torch.Generator | None = None,
               ) -> torch.Tensor:
        """:meth:`DiffusionPolicy.denoise`'s action chunks (the same noise from ``generator``)."""
        key = self._weights_key()
        if key != self._key:
            self._prepare()
            self._key = key
        policy = self.policy
        shape = (cond.shape[0], policy.horizon, policy.config.action_dim)
        x = torch.randn(shape, generator=generator, device="cpu").to(cond.device)
        guided = uncond is not None and cfg_weight != 0.0
        films = self._films(torch.cat([cond, uncond]) if guided else cond)  # type: ignore[list-item]
        with torch.jit.optimized_execution(False):
            epsilon = self._step_function(torch.cat([x, x]) if guided else x, films[0])
            for step_films, (beta, alpha, previous, direction) in zip(films, self.coefficients,
                                                                       strict=True):
                if guided:
                    eps_c, eps_u = epsilon(torch.cat([x, x]), step_films).chunk(2)
                    eps = (1.0 + cfg_weight) * eps_c - cfg_weight * eps_u
                else:
                    eps = epsilon(x, step_films)
                original = (x - beta * eps) / alpha
                if self.clip is not None:
                    original = original.clamp(-self.clip, self.clip)
                x = previous * original + direction * eps
        return x
