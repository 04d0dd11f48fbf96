"""The 1-D temporal U-Net denoiser with FiLM conditioning (the Diffusion Policy CNN backbone).

The U-Net runs over the action chunk's time axis. Every residual block is modulated by FiLM
(per-channel scale and bias) computed from the diffusion-step embedding concatenated with the
global conditioning (observation features, plus a domain code for one-hot/CFG cotraining).
Its convolutions are :class:`~cotrainctl.policy.tuning.TunedConv1d` (PyTorch's kernel until
:func:`cotrainctl.policy.tuning.tune` measures, or guesses, an im2col matrix product faster for
a shape).
"""

from __future__ import annotations

import math
from typing import cast

import torch
from torch import nn

from cotrainctl.policy.tuning import TunedConv1d


class SinusoidalPosEmb(nn.Module):
    """Sinusoidal embedding of the (scalar) diffusion step."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, steps: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        scale = math.log(10000) / max(1, half - 1)
        freqs = torch.exp(torch.arange(half, device=steps.device) * -scale)
        angles = steps.float()[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d → GroupNorm → Mish."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int
                 ) -> None:
        super().__init__(TunedConv1d(in_channels, out_channels, kernel_size,
                                     padding=kernel_size // 2),
                         nn.GroupNorm(n_groups, out_channels), nn.Mish())


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks, FiLM-modulated between them, plus a residual connection."""

    def __init__(self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int,
                 n_groups: int) -> None:
        super().__init__()
        self.block1 = Conv1dBlock(in_channels, out_channels, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_channels, out_channels, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.residual: nn.Module = (TunedConv1d(in_channels, out_channels, 1)
                                    if in_channels != out_channels else nn.Identity())
        self.out_channels = out_channels

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.block1(x)
        scale, bias = self.film(cond).reshape(-1, 2, self.out_channels, 1).unbind(1)
        out = self.block2(scale * out + bias)
        return out + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """Noise predictor ε(x_t, t, cond) over ``(B, horizon, action_dim)`` chunks."""

    def __init__(self, input_dim: int, global_cond_dim: int, step_embed_dim: int,
                 down_dims: tuple[int, ...], kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.step_encoder = nn.Sequential(
            SinusoidalPosEmb(step_embed_dim), nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(), nn.Linear(4 * step_embed_dim, step_embed_dim))
        cond_dim = step_embed_dim + global_cond_dim
        dims = (input_dim, *down_dims)
        in_out = list(zip(dims[:-1], dims[1:], strict=True))

        def block(c_in: int, c_out: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(c_in, c_out, cond_dim, kernel_size, n_groups)

        self.down = nn.ModuleList()
        for index, (c_in, c_out) in enumerate(in_out):
            last = index == len(in_out) - 1
            self.down.append(nn.ModuleList([
                block(c_in, c_out), block(c_out, c_out),
                TunedConv1d(c_out, c_out, 3, 2, 1) if not last else nn.Identity()]))
        mid = dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up = nn.ModuleList()
        for c_in, c_out in reversed(in_out[1:]):
            self.up.append(nn.ModuleList([
                block(2 * c_out, c_in), block(c_in, c_in),
                nn.ConvTranspose1d(c_in, c_in, 4, 2, 1)]))
        start = down_dims[0]
        self.final_block = Conv1dBlock(start, start, kernel_size, n_groups)
        self.final_conv = TunedConv1d(start, input_dim, 1)

    def forward(self, sample: torch.Tensor, steps: torch.Tensor, global_cond: torch.Tensor,
                return_final_activation: bool = False,
                ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """ε for ``sample`` (B, T, A) at diffusion ``steps`` (B,) under ``global_cond`` (B, C).

        With ``return_final_activation`` also returns the activation before the last 1×1
        convolution, flattened to ``(B, down_dims[0]·T)`` (used by the probe analyses).
        """
        x = sample.transpose(1, 2)
        cond = torch.cat([self.step_encoder(steps), global_cond], dim=-1)
        skips = []
        for level in self.down:
            res1, res2, downsample = cast(nn.ModuleList, level)
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for res in self.mid:
            x = res(x, cond)
        for level in self.up:
            res1, res2, upsample = cast(nn.ModuleList, level)
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(res2(res1(x, cond), cond))
        activation = self.final_block(x)
        out = self.final_conv(activation).transpose(1, 2)
        if return_final_activation:
            return out, activation.flatten(1)
        return out
