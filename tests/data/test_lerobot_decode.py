"""LeRobot itself reads a pixel dataset that ``cotrainctl export-dataset`` wrote.

Runs in LeRobot's environment (``scripts/lerobot-venv.sh``: LeRobot 0.4.4 with torchcodec as
its video decoder) and skips elsewhere. A small synthetic pixel dataset (three episodes of
different lengths, both cameras) is exported with the command, then opened offline with
``LeRobotDataset(repo_id, root)``: every frame is there, every camera image decodes at its own
index and close to its source frame (H.264 ``yuv444p`` near-lossless: a mean absolute error
below 0.02 on LeRobot's [0, 1] scale, about 5 grey levels), and the low-dim features come back
bit-exact as float32.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import numpy as np
import pytest

MISSING = [name for name in ("lerobot", "torchcodec") if importlib.util.find_spec(name) is None]
pytestmark = pytest.mark.skipif(
    bool(MISSING), reason=f"needs LeRobot's environment with its video decoder "
                          f"(scripts/lerobot-venv.sh); not installed: {', '.join(MISSING)}")

LENGTHS = (24, 31, 17)
IMAGE_SIZE = 48
FPS = 10
REPO_ID = "cotrainctl/decode-check"
CAMERAS = ("overhead_camera", "wrist_camera")
LOWDIM = ("state", "slider_state", "target", "action")
#: mean absolute error allowed per decoded image, on LeRobot's [0, 1] scale
TOLERANCE = 0.02


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    """A pixel dataset written by ``cotrainctl export-dataset``, and its source arrays."""
    from cotrainctl.cli import app as app_module
    from cotrainctl.data.episodes import EpisodeDataset, EpisodeWriter
    from cotrainctl.testing.datasets import synthetic_episode

    root = tmp_path_factory.mktemp("lerobot-decode")
    rng = np.random.default_rng(7)
    writer = EpisodeWriter(root / "demos.zarr", {"env": "synthetic", "fps": FPS})
    for length in LENGTHS:
        writer.add(synthetic_episode(rng, length, IMAGE_SIZE))
    out = root / "exported"
    argv = sys.argv
    sys.argv = ["cotrainctl", "export-dataset", str(root / "demos.zarr"), "-o", str(out),
                "--fps", str(FPS)]
    try:
        code = app_module.handle_errors(app_module.build_app())
    finally:
        sys.argv = argv
    assert code == 0
    return out, EpisodeDataset.open(root / "demos.zarr").arrays()


def _open(root: Path, monkeypatch: pytest.MonkeyPatch, **kwargs):  # type: ignore[no-untyped-def]
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_LEROBOT_HOME", str(root.parent / "hf-lerobot-home"))
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id=REPO_ID, root=root, **kwargs)


def _source_image(arrays: dict[str, np.ndarray], camera: str, index: int) -> np.ndarray:
    """The source frame as LeRobot returns images: float (C, H, W) in [0, 1]."""
    return arrays[camera][index].transpose(2, 0, 1).astype(np.float64) / 255.0


def test_lerobot_decodes_every_frame_of_an_exported_pixel_dataset(
        exported: tuple[Path, dict[str, np.ndarray]], monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    root, arrays = exported
    dataset = _open(root, monkeypatch)
    assert dataset.video_backend == "torchcodec"
    assert dataset.num_episodes == len(LENGTHS)
    assert dataset.num_frames == len(dataset) == sum(LENGTHS)
    assert dataset.fps == FPS
    ends = np.cumsum(LENGTHS)
    errors: dict[str, list[float]] = {camera: [] for camera in CAMERAS}
    decoded: dict[str, list[np.ndarray]] = {camera: [] for camera in CAMERAS}
    start = time.perf_counter()
    for index in range(len(dataset)):
        item = dataset[index]
        episode = int(np.searchsorted(ends, index, side="right"))
        assert int(item["episode_index"]) == episode
        assert int(item["frame_index"]) == index - (ends[episode - 1] if episode else 0)
        assert int(item["index"]) == index
        for name in LOWDIM:  # float32 in, float32 out: bit-exact
            value = item[f"observation.{name}" if name != "action" else "action"]
            assert value.dtype == torch.float32
            assert torch.equal(value, torch.from_numpy(arrays[name][index].astype(np.float32)))
        for camera in CAMERAS:
            image = item[f"observation.images.{camera}"]
            assert image.dtype == torch.float32
            assert tuple(image.shape) == (3, IMAGE_SIZE, IMAGE_SIZE)
            assert 0.0 <= float(image.min()) and float(image.max()) <= 1.0
            pixels = image.numpy().astype(np.float64)
            errors[camera].append(float(np.abs(pixels - _source_image(arrays, camera, index))
                                        .mean()))
            decoded[camera].append(pixels)
    seconds = time.perf_counter() - start
    for camera in CAMERAS:
        worst = max(errors[camera])
        assert worst < TOLERANCE, (camera, worst, int(np.argmax(errors[camera])))
    # frame order: each decoded image is nearest to the source frame of its own index (the
    # disc moves every frame, so a frame taken from a neighbouring timestamp would show)
    ours = np.stack(decoded["overhead_camera"])
    theirs = arrays["overhead_camera"].transpose(0, 3, 1, 2).astype(np.float64) / 255.0
    for first, stop in zip([0, *ends[:-1]], ends, strict=True):
        distances = np.abs(ours[first:stop, None] - theirs[None, first:stop]).mean(axis=(2, 3, 4))
        assert (distances.argmin(axis=1) == np.arange(stop - first)).all()
    print(f"\nLeRobotDataset decoded {len(dataset)} frames x {len(CAMERAS)} cameras "
          f"({IMAGE_SIZE}x{IMAGE_SIZE}) in {seconds:.2f} s; mean abs error "
          + ", ".join(f"{camera} {np.mean(errors[camera]):.4f} (max {max(errors[camera]):.4f})"
                      for camera in CAMERAS))


def test_lerobot_decodes_a_frame_history_across_the_video_file(
        exported: tuple[Path, dict[str, np.ndarray]], monkeypatch: pytest.MonkeyPatch) -> None:
    """What a policy's training batch asks for: the previous and current frame of a camera."""
    root, arrays = exported
    key = "observation.images.wrist_camera"
    dataset = _open(root, monkeypatch, delta_timestamps={key: [-1 / FPS, 0.0]},
                    episodes=[1, 2])
    index = LENGTHS[0] + 10  # frame 10 of episode 1 (the second one) in the shared file
    item = dataset[10]
    assert int(item["index"]) == index
    frames = item[key]
    assert tuple(frames.shape) == (2, 3, IMAGE_SIZE, IMAGE_SIZE)
    assert not bool(item[f"{key}_is_pad"].any())
    for k, source in enumerate((index - 1, index)):
        error = np.abs(frames[k].numpy() - _source_image(arrays, "wrist_camera", source)).mean()
        assert error < TOLERANCE, (k, error)
