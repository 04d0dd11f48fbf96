import torch

from cotrainctl.policy.vision import SpatialSoftmax, center_crop, random_crop


def test_spatial_softmax_returns_the_hot_spot_coordinates() -> None:
    pool = SpatialSoftmax(in_channels=1, keypoints=1)
    with torch.no_grad():
        pool.heatmaps.weight.fill_(1.0)
        pool.heatmaps.bias.zero_()
    features = torch.zeros(1, 1, 5, 9)
    features[0, 0, 4, 0] = 100.0  # bottom-left corner
    x, y = pool(features)[0].tolist()
    assert abs(x - (-1.0)) < 1e-4 and abs(y - 1.0) < 1e-4


def test_crops() -> None:
    images = torch.arange(2 * 3 * 8 * 8, dtype=torch.float32).reshape(2, 3, 8, 8)
    centre = center_crop(images, 6)
    torch.testing.assert_close(centre, images[:, :, 1:7, 1:7])
    crops = random_crop(images, 6, torch.Generator().manual_seed(0))
    assert crops.shape == (2, 3, 6, 6)
    again = random_crop(images, 6, torch.Generator().manual_seed(0))
    torch.testing.assert_close(crops, again)
