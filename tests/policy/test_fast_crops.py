"""The one-gather crops cut what a per-image loop cuts, with the same offsets."""

import torch

from cotrainctl.policy.vision import (
    center_crop,
    center_crop_hwc,
    crop_offsets,
    random_crop,
    random_crop_hwc,
)


def _loop_crop(images: torch.Tensor, size: int, seed: int) -> torch.Tensor:
    n, _, height, width = images.shape
    tops, lefts = crop_offsets(n, height, width, size, torch.Generator().manual_seed(seed))
    return torch.stack([images[i, :, t:t + size, left:left + size]
                        for i, (t, left) in enumerate(zip(tops.tolist(), lefts.tolist(),
                                                          strict=True))])


def test_batch_crops_match_the_per_image_loop() -> None:
    images = torch.randint(0, 256, (7, 3, 12, 10), dtype=torch.uint8)
    expected = _loop_crop(images, 6, seed=5)
    nchw = random_crop(images, 6, torch.Generator().manual_seed(5))
    hwc = random_crop_hwc(images.permute(0, 2, 3, 1), 6, torch.Generator().manual_seed(5))
    assert torch.equal(nchw, expected)
    assert torch.equal(hwc.permute(0, 3, 1, 2), expected)
    assert nchw.is_contiguous(memory_format=torch.channels_last)
    offsets = {(int(t), int(u)) for t, u in zip(*crop_offsets(
        7, 12, 10, 6, torch.Generator().manual_seed(5)), strict=True)}
    assert len(offsets) > 1  # independent offsets per image


def test_centre_crops_agree() -> None:
    images = torch.arange(2 * 9 * 8 * 3).reshape(2, 9, 8, 3)
    assert torch.equal(center_crop_hwc(images, 5).permute(0, 3, 1, 2),
                       center_crop(images.permute(0, 3, 1, 2), 5))
