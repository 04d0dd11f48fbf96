"""A plain-torch Diffusion Policy: the baseline "what anyone would write" of bench_train.py.

The same architecture as cotrainctl's policy — one ResNet18 with GroupNorm(channels/16) per
camera and a spatial softmax, the 1-D conditional U-Net with FiLM, DDPM training and DDIM
sampling from diffusers — written the textbook way and sharing no code with the project:
NCHW tensors, ``nn.Conv1d``, ``torch.optim.AdamW`` with its defaults, an EMA loop over the
parameters, one random crop offset per batch, the loss read with ``.item()`` every step.
With no cameras it is the state policy: the normalized low-dimensional observations go to
the U-Net as they are (an identity encoder).
"""

from __future__ import annotations

import copy
import math

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn
from torch.nn import functional as F


def _gn(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, channels // 16), channels)


class Block(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = _gn(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = _gn(c_out)
        self.down = None
        if stride != 1 or c_in != c_out:
            self.down = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), _gn(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.down is None else self.down(x)
        out = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(out)) + identity)


class Encoder(nn.Module):
    """ResNet18-GN trunk + spatial softmax keypoints."""

    def __init__(self, width: int, keypoints: int) -> None:
        super().__init__()
        layers: list[nn.Module] = [nn.Conv2d(3, width, 7, 2, 3, bias=False), _gn(width),
                                   nn.ReLU(), nn.MaxPool2d(3, 2, 1)]
        c = width
        for i, c_out in enumerate((width, 2 * width, 4 * width, 8 * width)):
            layers += [Block(c, c_out, 1 if i == 0 else 2), Block(c_out, c_out, 1)]
            c = c_out
        self.backbone = nn.Sequential(*layers)
        self.keypoints = nn.Conv2d(c, keypoints, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        features = self.keypoints(self.backbone(x))
        n, k, h, w = features.shape
        attention = F.softmax(features.reshape(n, k, h * w), dim=-1)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-1, 1, w),
                                indexing="ij")
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)  # (h·w, 2)
        return (attention @ grid).reshape(n, 2 * k)


class Conv1dBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2),
                                   nn.GroupNorm(groups, c_out), nn.Mish())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ResBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(c_in, c_out, kernel, groups),
                                     Conv1dBlock(c_out, c_out, kernel, groups)])
        self.c_out = c_out
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x)
        film = self.cond_encoder(cond).reshape(-1, 2, self.c_out, 1)
        out = film[:, 0] * out + film[:, 1]
        return self.blocks[1](out) + self.residual(x)


class Unet(nn.Module):
    def __init__(self, action_dim: int, cond_dim: int, embed: int, dims: tuple[int, ...],
                 kernel: int, groups: int) -> None:
        super().__init__()
        self.embed = embed
        self.step_mlp = nn.Sequential(nn.Linear(embed, 4 * embed), nn.Mish(),
                                      nn.Linear(4 * embed, embed))
        cond = embed + cond_dim
        all_dims = (action_dim, *dims)
        pairs = list(zip(all_dims[:-1], all_dims[1:], strict=True))
        self.downs = nn.ModuleList()
        for i, (a, b) in enumerate(pairs):
            self.downs.append(nn.ModuleList([
                ResBlock(a, b, cond, kernel, groups), ResBlock(b, b, cond, kernel, groups),
                nn.Conv1d(b, b, 3, 2, 1) if i < len(pairs) - 1 else nn.Identity()]))
        self.mids = nn.ModuleList([ResBlock(dims[-1], dims[-1], cond, kernel, groups)
                                   for _ in range(2)])
        self.ups = nn.ModuleList()
        for a, b in reversed(pairs[1:]):
            self.ups.append(nn.ModuleList([
                ResBlock(2 * b, a, cond, kernel, groups), ResBlock(a, a, cond, kernel, groups),
                nn.ConvTranspose1d(a, a, 4, 2, 1)]))
        self.final = nn.Sequential(Conv1dBlock(dims[0], dims[0], kernel, groups),
                                   nn.Conv1d(dims[0], action_dim, 1))

    def step_embedding(self, t: torch.Tensor) -> torch.Tensor:
        half = self.embed // 2
        freqs = torch.exp(torch.arange(half) * -(math.log(10000) / (half - 1)))
        angles = t.float()[:, None] * freqs[None]
        return self.step_mlp(torch.cat([angles.sin(), angles.cos()], dim=-1))

    def forward(self, x: torch.Tensor, t: torch.Tensor, global_cond: torch.Tensor
                ) -> torch.Tensor:
        x = x.transpose(1, 2)
        cond = torch.cat([self.step_embedding(t), global_cond], dim=-1)
        skips = []
        for res1, res2, down in self.downs:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for mid in self.mids:
            x = mid(x, cond)
        for res1, res2, up in self.ups:
            x = up(res2(res1(torch.cat([x, skips.pop()], dim=1), cond), cond))
        return self.final(x).transpose(1, 2)


class ReplicaPolicy(nn.Module):
    """Cameras (or none) + low-dim observations → U-Net conditioning; DDPM loss; DDIM sampling.

    Args mirror a cotrainctl ``PolicyConfig`` (the bench passes its fields).
    """

    def __init__(self, *, cameras: tuple[str, ...], width: int, keypoints: int, crop: int,
                 lowdim: dict[str, int], n_obs_steps: int, horizon: int, action_dim: int,
                 down_dims: tuple[int, ...], step_embed: int, kernel: int = 5, groups: int = 8,
                 train_steps: int = 100, inference_steps: int = 10) -> None:
        super().__init__()
        self.cameras, self.crop, self.lowdim = cameras, crop, lowdim
        self.n_obs_steps, self.horizon, self.action_dim = n_obs_steps, horizon, action_dim
        self.encoders = nn.ModuleDict({c: Encoder(width, keypoints) for c in cameras})
        per_step = len(cameras) * 2 * keypoints + sum(lowdim.values())
        self.unet = Unet(action_dim, n_obs_steps * per_step, step_embed, down_dims, kernel,
                         groups)
        schedule = {"num_train_timesteps": train_steps, "beta_schedule": "squaredcos_cap_v2",
                    "clip_sample": True, "prediction_type": "epsilon"}
        self.noise_scheduler = DDPMScheduler(**schedule)
        self.ddim = DDIMScheduler(**schedule)
        self.inference_steps = inference_steps

    def global_cond(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        b, steps = batch["action"].shape[0], self.n_obs_steps
        parts = [batch[k][:, :steps].float() for k in self.lowdim]  # normalized upstream
        for name, encoder in self.encoders.items():
            images = batch[name][:, :steps].reshape(b * steps, *batch[name].shape[2:])
            x = images.permute(0, 3, 1, 2).float() / 255.0 * 2.0 - 1.0
            if self.training:  # one random crop offset for the batch (torchvision RandomCrop)
                top = int(torch.randint(0, x.shape[-2] - self.crop + 1, ()))
                left = int(torch.randint(0, x.shape[-1] - self.crop + 1, ()))
            else:
                top = (x.shape[-2] - self.crop) // 2
                left = (x.shape[-1] - self.crop) // 2
            x = x[..., top:top + self.crop, left:left + self.crop]
            parts.append(encoder(x).reshape(b, steps, -1))
        return torch.cat(parts, dim=-1).reshape(b, -1)

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        actions = batch["action"]
        noise = torch.randn_like(actions)
        t = torch.randint(0, self.noise_scheduler.config.num_train_timesteps, (len(actions),))
        noisy = self.noise_scheduler.add_noise(actions, noise, t)
        return F.mse_loss(self.unet(noisy, t, self.global_cond(batch)), noise)

    @torch.no_grad()
    def predict(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        cond = self.global_cond(batch)
        x = torch.randn(cond.shape[0], self.horizon, self.action_dim)
        self.ddim.set_timesteps(self.inference_steps)
        for t in self.ddim.timesteps:
            eps = self.unet(x, torch.full((cond.shape[0],), int(t)), cond)
            x = self.ddim.step(eps, t, x).prev_sample
        return x


class ReplicaTrainer:
    """AdamW with its defaults, an EMA loop, ``loss.item()`` per step."""

    def __init__(self, policy: ReplicaPolicy, lr: float = 1e-4) -> None:
        self.policy = policy.train()
        self.ema = copy.deepcopy(policy).eval().requires_grad_(False)
        self.optimizer = torch.optim.AdamW(policy.parameters(), lr=lr, betas=(0.95, 0.999),
                                           weight_decay=1e-6)
        self.steps = 0

    def step(self, batch: dict[str, torch.Tensor]) -> float:
        loss = self.policy.loss(batch)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        self.steps += 1
        decay = min(0.9999, 1 - (1 + self.steps) ** -0.75)
        with torch.no_grad():
            for average, param in zip(self.ema.parameters(), self.policy.parameters(),
                                      strict=True):
                average.mul_(decay).add_(param, alpha=1 - decay)
        return loss.item()
