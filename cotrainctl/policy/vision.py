"""Image encoders with GroupNorm and spatial-softmax pooling, one per camera.

Two trunks (the policy config's ``encoder``):

* ``resnet18`` — the paper's encoder, described below;
* ``convnet`` — a four-layer CNN sized for a CPU (:class:`ConvNetTrunk`): it downsamples 4×
  instead of 32×, so that the spatial softmax sees a 14×14 map of a 56² crop (the ResNet18
  leaves 2×2 of the tiny preset's 42² crops, where keypoints cannot say where the T is).

The ResNet18 is the standard one (7×7 stem, four stages of two basic blocks) with every
BatchNorm replaced by GroupNorm(channels / 16), as in the paper's configs: batch statistics
would mix the sim and target domains of a cotraining batch. The global average pool is
replaced by a spatial softmax that returns the expected (x, y) of learned keypoints.

The stem and each stage are :class:`~cotrainctl.policy.tuning.MemoryFormatted`: each runs in
the memory format (NHWC or NCHW) that :func:`cotrainctl.policy.tuning.tune` measured fastest
for its shape, or guessed (NHWC until tuned). Crops index the whole batch at once.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from cotrainctl.policy.tuning import MemoryFormatted


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm with 16 channels per group (at least one group)."""
    return nn.GroupNorm(max(1, channels // 16), channels)


class BasicBlock(nn.Module):
    """The ResNet basic block: two 3×3 convolutions and a (projected) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.norm1 = group_norm(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.norm2 = group_norm(out_channels)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False),
                group_norm(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return F.relu(out + self.shortcut(x))


class ResNet18Trunk(nn.Module):
    """ResNet18 without pooling and classifier: ``(B, 3, H, W)`` → ``(B, 8·width, H/32, W/32)``."""

    def __init__(self, width: int = 64) -> None:
        super().__init__()
        self.stem = MemoryFormatted(
            nn.Conv2d(3, width, 7, 2, 3, bias=False), group_norm(width), nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1))
        stages = []
        channels = width
        for index, out_channels in enumerate((width, 2 * width, 4 * width, 8 * width)):
            stride = 1 if index == 0 else 2
            stages.append(MemoryFormatted(BasicBlock(channels, out_channels, stride),
                                          BasicBlock(out_channels, out_channels, 1)))
            channels = out_channels
        self.stages = nn.Sequential(*stages)
        self.out_channels = channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(x))


class ConvNetTrunk(nn.Module):
    """A CPU-sized trunk: ``(B, 3, H, W)`` → ``(B, 2·width, ⌈H/4⌉, ⌈W/4⌉)``.

    A 5×5 stride-2 convolution, a 3×3 stride-2 one, then two 3×3 at that resolution, each with
    GroupNorm and ReLU (the spatial-autoencoder encoder of Finn et al. 2016, the
    ``ShallowConv`` of robomimic, in this module's norms). The input stays NCHW.
    """

    def __init__(self, width: int = 16) -> None:
        super().__init__()
        wide = 2 * width
        self.layers = nn.Sequential(
            nn.Conv2d(3, width, 5, 2, 2, bias=False), group_norm(width), nn.ReLU(inplace=True),
            nn.Conv2d(width, wide, 3, 2, 1, bias=False), group_norm(wide), nn.ReLU(inplace=True),
            nn.Conv2d(wide, wide, 3, 1, 1, bias=False), group_norm(wide), nn.ReLU(inplace=True),
            nn.Conv2d(wide, wide, 3, 1, 1, bias=False), group_norm(wide), nn.ReLU(inplace=True))
        self.out_channels = wide

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x.contiguous())


#: the camera trunks by the policy config's ``encoder`` name, and how much each downsamples
TRUNKS: dict[str, type[nn.Module]] = {"resnet18": ResNet18Trunk, "convnet": ConvNetTrunk}
DOWNSAMPLING: dict[str, int] = {"resnet18": 32, "convnet": 4}


class SpatialSoftmax(nn.Module):
    """Keypoints as the softmax-weighted mean (x, y) of learned 1×1-conv heat maps."""

    def __init__(self, in_channels: int, keypoints: int) -> None:
        super().__init__()
        self.heatmaps = nn.Conv2d(in_channels, keypoints, 1)
        self.keypoints = keypoints

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        batch, _, height, width = features.shape
        maps = self.heatmaps(features).flatten(2)  # (B, K, H·W)
        weights = torch.softmax(maps, dim=-1)
        ys = torch.linspace(-1.0, 1.0, height, device=features.device, dtype=weights.dtype)
        xs = torch.linspace(-1.0, 1.0, width, device=features.device, dtype=weights.dtype)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        expected_x = (weights * grid_x.reshape(1, 1, -1)).sum(-1)
        expected_y = (weights * grid_y.reshape(1, 1, -1)).sum(-1)
        return torch.stack([expected_x, expected_y], dim=-1).reshape(batch, 2 * self.keypoints)


class CameraEncoder(nn.Module):
    """One camera: a trunk (:data:`TRUNKS`) + spatial softmax → ``2·keypoints`` features."""

    def __init__(self, width: int, keypoints: int, encoder: str = "resnet18") -> None:
        super().__init__()
        if encoder not in TRUNKS:
            raise ValueError(f"encoder must be one of {', '.join(TRUNKS)}; got {encoder!r}")
        self.trunk = TRUNKS[encoder](width)
        self.pool = SpatialSoftmax(self.trunk.out_channels, keypoints)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.pool(self.trunk(images))


def crop_offsets(n: int, height: int, width: int, size: int,
                 generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Random top and left offsets ``(n,)`` of ``size × size`` crops (tops drawn first)."""
    tops = torch.randint(0, height - size + 1, (n,), generator=generator)
    lefts = torch.randint(0, width - size + 1, (n,), generator=generator)
    return tops, lefts


def _crop_index(tops: torch.Tensor, lefts: torch.Tensor, size: int, device: torch.device
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    span = torch.arange(size)
    rows = (tops[:, None] + span)[:, :, None]
    cols = (lefts[:, None] + span)[:, None, :]
    batch = torch.arange(len(tops))[:, None, None]
    return batch.to(device), rows.to(device), cols.to(device)


def random_crop(images: torch.Tensor, size: int, generator: torch.Generator | None) -> torch.Tensor:
    """An independent random ``size × size`` crop per image of ``(N, C, H, W)``.

    One gather over the whole batch; the result is NHWC in memory (``channels_last``).
    """
    n, _, height, width = images.shape
    if size == height and size == width:
        return images
    batch, rows, cols = _crop_index(*crop_offsets(n, height, width, size, generator), size,
                                    images.device)
    return images[batch, :, rows, cols].permute(0, 3, 1, 2)  # indexing gives (N, c, c, C)


def random_crop_hwc(images: torch.Tensor, size: int, generator: torch.Generator | None
                    ) -> torch.Tensor:
    """:func:`random_crop` of channel-last ``(N, H, W, C)`` images (the same offsets)."""
    n, height, width, _ = images.shape
    if size == height and size == width:
        return images
    batch, rows, cols = _crop_index(*crop_offsets(n, height, width, size, generator), size,
                                    images.device)
    return images[batch, rows, cols]


def center_crop(images: torch.Tensor, size: int) -> torch.Tensor:
    """The centre ``size × size`` crop of ``(N, C, H, W)``."""
    height, width = images.shape[-2:]
    top = (height - size) // 2
    left = (width - size) // 2
    return images[..., top:top + size, left:left + size]


def center_crop_hwc(images: torch.Tensor, size: int) -> torch.Tensor:
    """The centre ``size × size`` crop of ``(N, H, W, C)``."""
    height, width = images.shape[1:3]
    top = (height - size) // 2
    left = (width - size) // 2
    return images[:, top:top + size, left:left + size]
