"""LeRobot v3 datasets in and out: layout, round trip, key mapping, resizing, bad input."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

import pyarrow as pa  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from cotrainctl.data.episodes import EpisodeDataset, EpisodeWriter  # noqa: E402
from cotrainctl.data.lerobot import (  # noqa: E402
    convert_to_zarr,
    export_lerobot,
    read_info,
    require_extra,
    resize_crop,
    resolve_mapping,
)
from cotrainctl.errors import DatasetError  # noqa: E402
from cotrainctl.testing.cli import run_cli as cli

LENGTHS = (20, 17)


def _camera(n: int, flip: bool) -> np.ndarray:
    """Smooth gradients plus a moving block: what a codec keeps within a few grey levels."""
    frames = np.zeros((n, 32, 32, 3), np.uint8)
    ramp = np.linspace(0, 255, 32).astype(np.uint8)
    for i in range(n):
        frames[i, :, :, 0] = ramp[None, :]
        frames[i, :, :, 1] = ramp[:, None]
        frames[i, :, :, 2] = 90
        frames[i, 8:20, i:i + 10, 1] = 220  # one column further every frame
    return 255 - frames if flip else frames


@pytest.fixture
def zarr_dataset(tmp_path: Path) -> Path:
    """Two episodes (20 and 17 frames) with both cameras and every low-dim field."""
    rng = np.random.default_rng(0)
    path = tmp_path / "demos.zarr"
    writer = EpisodeWriter(path, {"scenario": "target", "env": "target"})
    for n in LENGTHS:
        writer.add({"state": rng.normal(size=(n, 3)), "slider_state": rng.normal(size=(n, 3)),
                    "target": rng.normal(size=(n, 3)), "action": rng.normal(size=(n, 2)),
                    "overhead_camera": _camera(n, False), "wrist_camera": _camera(n, True)})
    return path


def _assert_same(a: EpisodeDataset, b: EpisodeDataset, image_tolerance: float = 3.0) -> None:
    assert a.episode_ends.tolist() == b.episode_ends.tolist()
    left, right = a.arrays(), b.arrays()
    assert sorted(left) == sorted(right)
    for key in ("state", "slider_state", "target", "action"):
        np.testing.assert_allclose(right[key], left[key], atol=1e-6)
    for key in ("overhead_camera", "wrist_camera"):
        assert right[key].shape == left[key].shape and right[key].dtype == np.uint8
        diff = np.abs(right[key].astype(float) - left[key].astype(float))
        assert diff.mean() < image_tolerance, (key, diff.mean())
    # frame order: every decoded frame is nearest to the source frame of its own index
    ours, theirs = right["overhead_camera"].astype(float), left["overhead_camera"].astype(float)
    for start, stop in zip([0, *a.episode_ends[:-1]], a.episode_ends, strict=True):
        distances = np.abs(ours[start:stop, None] - theirs[None, start:stop]).mean(axis=(2, 3, 4))
        assert (distances.argmin(axis=1) == np.arange(stop - start)).all()


def test_export_writes_the_v3_layout(zarr_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "lerobot"
    summary = export_lerobot(EpisodeDataset.open(zarr_dataset), out, fps=10)
    assert summary["episodes"] == 2 and summary["frames"] == sum(LENGTHS)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10
    assert info["total_episodes"] == 2 and info["total_frames"] == sum(LENGTHS)
    assert info["chunks_size"] == 1000
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == ("videos/{video_key}/chunk-{chunk_index:03d}/"
                                  "file-{file_index:03d}.mp4")
    features = info["features"]
    assert features["observation.state"] == {"dtype": "float32", "shape": [3],
                                             "names": ["x", "y", "theta"]}
    assert features["action"]["shape"] == [2]
    camera = features["observation.images.overhead_camera"]
    assert camera["dtype"] == "video" and camera["shape"] == [32, 32, 3]
    for index in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert index in features
    frames = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    assert frames.num_rows == sum(LENGTHS)
    assert frames.column("episode_index").to_pylist() == [0] * 20 + [1] * 17
    assert frames.column("index").to_pylist() == list(range(sum(LENGTHS)))
    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    rows = episodes.to_pylist()
    assert [r["length"] for r in rows] == list(LENGTHS)
    assert [r["dataset_from_index"] for r in rows] == [0, 20]
    key = "videos/observation.images.overhead_camera"
    assert rows[1][f"{key}/from_timestamp"] == pytest.approx(2.0)
    assert rows[1][f"{key}/to_timestamp"] == pytest.approx(3.7)
    tasks = pq.read_table(out / "meta" / "tasks.parquet")
    assert tasks.column("task_index").to_pylist() == [0]
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert stats["observation.state"]["count"] == [sum(LENGTHS)]
    assert np.shape(stats["observation.images.wrist_camera"]["mean"]) == (3, 1, 1)
    assert (out / "videos" / "observation.images.wrist_camera" / "chunk-000" /
            "file-000.mp4").stat().st_size > 0


def test_round_trip_keeps_values_images_and_episode_boundaries(zarr_dataset: Path,
                                                               tmp_path: Path) -> None:
    out = tmp_path / "lerobot"
    export_lerobot(EpisodeDataset.open(zarr_dataset), out, fps=10)
    back = tmp_path / "back.zarr"
    summary = convert_to_zarr(out, back)
    assert summary["episodes"] == 2 and summary["frames"] == sum(LENGTHS)
    restored = EpisodeDataset.open(back)
    _assert_same(EpisodeDataset.open(zarr_dataset), restored)
    assert restored.attrs["scenario"] == "target" and restored.attrs["fps"] == 10


def test_resize_then_centre_crop_keeps_the_middle() -> None:
    frames = np.zeros((2, 32, 64, 3), np.uint8)
    frames[:, :, :16, 0] = 255  # left quarter red
    frames[:, :, 16:48, 1] = 255  # middle half green
    frames[:, :, 48:, 2] = 255  # right quarter blue
    out = resize_crop(frames, (16, 16))  # 32x64 → 16x32, then columns 8..24
    assert out.shape == (2, 16, 16, 3)
    inner = out[:, :, 1:-1]  # the outermost columns blend with the cropped-off colours
    assert inner[..., 1].min() >= 250 and inner[..., 0].max() <= 5 and inner[..., 2].max() <= 5
    assert out[..., 0].max() < 64 and out[..., 2].max() < 64


def _write_state_only(root: Path, names: dict[str, int]) -> Path:
    """A hand-made state-only v3 dataset: one 6-vector (pusher + slider) and actions."""
    rng = np.random.default_rng(1)
    n = sum(LENGTHS)
    columns = {}
    for name, width in names.items():
        values = rng.normal(size=(n, width)).astype(np.float32)
        columns[name] = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), width)
    columns["episode_index"] = pa.array([0] * LENGTHS[0] + [1] * LENGTHS[1], pa.int64())
    columns["frame_index"] = pa.array([*range(LENGTHS[0]), *range(LENGTHS[1])], pa.int64())
    (root / "data" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(columns), root / "data" / "chunk-000" / "file-000.parquet")
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table({"episode_index": [0, 1], "length": list(LENGTHS)}),
                   root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    features = {name: {"dtype": "float32", "shape": [w], "names": None}
                for name, w in names.items()}
    (root / "meta" / "info.json").write_text(json.dumps({
        "codebase_version": "v3.0", "fps": 15, "features": features, "total_episodes": 2,
        "total_frames": n, "chunks_size": 1000,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"}))
    return root


def test_mapping_picks_slices_of_a_vector_feature(tmp_path: Path) -> None:
    root = _write_state_only(tmp_path / "real", {"observation.state": 6, "action": 2})
    with pytest.raises(DatasetError, match=r"state needs 3 values, 'observation.state' gives 6"):
        resolve_mapping(read_info(root), {})
    summary = convert_to_zarr(root, tmp_path / "out.zarr", {
        "state": "observation.state[0:3]", "slider_state": "observation.state[3:6]"})
    assert summary["mapping"]["slider_state"] == "observation.state[3:6]"
    data = EpisodeDataset.open(tmp_path / "out.zarr").arrays()
    vector = np.asarray(pq.read_table(root / "data" / "chunk-000" / "file-000.parquet")
                        .column("observation.state").to_pylist(), np.float32)
    np.testing.assert_array_equal(data["state"], vector[:, :3])
    np.testing.assert_array_equal(data["slider_state"], vector[:, 3:])
    assert "overhead_camera" not in data


def test_cli_export_then_import_round_trip_with_resize(monkeypatch, capsys,  # type: ignore[no-untyped-def]
                                                       zarr_dataset: Path, tmp_path: Path) -> None:
    store = str(tmp_path / "store")
    code, out, err = cli(monkeypatch, capsys, "import", str(zarr_dataset), "--copy",
                         "--store", store)
    assert code == 0, err
    task = out.split("as task ")[1].split(";")[0]
    exported = tmp_path / "exported"
    code, out, err = cli(monkeypatch, capsys, "export-dataset", task, "-o", str(exported),
                         "--store", store)
    assert code == 0, err
    assert "2 episodes, 37 frames at 10 fps" in out
    code, out, err = cli(monkeypatch, capsys, "import", str(exported), "--store", store)
    assert code == 0, err
    converted = Path(out.split("datasets.target.path: ")[1].strip())
    assert converted.name == "episodes.zarr" and converted.parent.parent.name == "import"
    _assert_same(EpisodeDataset.open(zarr_dataset), EpisodeDataset.open(converted))
    code, out, err = cli(monkeypatch, capsys, "import", str(exported), "--image-size", "16,24",
                         "--store", store)
    assert code == 0, err
    resized = EpisodeDataset.open(Path(out.split("datasets.target.path: ")[1].strip()))
    assert resized.image_shape() == (16, 24, 3)
    assert resized.episode_ends.tolist() == [20, 37]
    code, _, _ = cli(monkeypatch, capsys, "verify", "--store", store)
    assert code == 0


def _store_digest(store: Path) -> list[str]:
    return sorted(str(p.relative_to(store)) for p in store.rglob("*")) if store.exists() else []


@pytest.mark.parametrize("case, message", [
    ("plain folder", "neither a zarr episode store (zarr.json) nor a LeRobot v3 dataset"),
    ("garbage info", "meta/info.json: not UTF-8 text"),
    ("old version", "codebase_version is 'v2.1'"),
    ("missing key", "no source for action (required: state, action)"),
    ("unknown feature", "the dataset has no feature 'observation.nope'; it has: "
                        "observation.state (float32, [3])"),
    ("unknown field", "<command line>: --map: unknown field 'pose'"),
    ("bad size", "<command line>: --image-size: 'big' is not an image size"),
])
def test_bad_input_exits_2_and_touches_nothing(monkeypatch, capsys, tmp_path: Path,  # type: ignore[no-untyped-def]
                                               case: str, message: str) -> None:
    root = tmp_path / "data"
    extra: list[str] = []
    if case == "plain folder":
        root.mkdir()
        (root / "notes.txt").write_text("hello")
    elif case == "garbage info":
        (root / "meta").mkdir(parents=True)
        (root / "meta" / "info.json").write_bytes(bytes(range(256)) * 4)
    else:
        _write_state_only(root, {"observation.state": 3,
                                 "act" if case == "missing key" else "action": 2})
        if case == "old version":
            info = json.loads((root / "meta" / "info.json").read_text())
            (root / "meta" / "info.json").write_text(json.dumps({**info,
                                                                 "codebase_version": "v2.1"}))
        extra = {"unknown feature": ["--map", "target=observation.nope"],
                 "unknown field": ["--map", "pose=observation.state"],
                 "bad size": ["--image-size", "big"]}.get(case, [])
    store = tmp_path / "store"
    source_before = _store_digest(root)
    code, _, err = cli(monkeypatch, capsys, "import", str(root), *extra, "--store", str(store))
    assert code == 2
    assert message in err.replace("\n", " "), err
    assert "Traceback" not in err
    assert not store.exists()
    assert _store_digest(root) == source_before


def test_a_broken_video_stops_the_import_before_the_store(monkeypatch, capsys,  # type: ignore[no-untyped-def]
                                                          zarr_dataset: Path,
                                                          tmp_path: Path) -> None:
    out = tmp_path / "lerobot"
    export_lerobot(EpisodeDataset.open(zarr_dataset), out, fps=10)
    video = out / "videos" / "observation.images.wrist_camera" / "chunk-000" / "file-000.mp4"
    video.write_bytes(b"\x00\x01garbage" * 100)
    code, _, err = cli(monkeypatch, capsys, "import", str(out), "--store",
                       str(tmp_path / "store"))
    assert code == 2 and f"{video}: cannot decode the video" in err.replace("\n", "")
    assert not (tmp_path / "store").exists()


def test_mapping_file_errors_name_the_line(monkeypatch, capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    root = _write_state_only(tmp_path / "data", {"observation.state": 6, "action": 2})
    mapping = tmp_path / "map.yaml"
    mapping.write_text("# pusher pose first\nstate: observation.state[0:3]\n"
                       "slider_state: observation.state[2:6]\n")
    code, _, err = cli(monkeypatch, capsys, "import", str(root), "--mapping", str(mapping),
                       "--store", str(tmp_path / "store"))
    assert code == 2
    assert f"{mapping}:3: slider_state needs 3 values, 'observation.state[2:6]' gives 4" in \
        err.replace("\n", " ")
    assert not (tmp_path / "store").exists()


def test_missing_extra_names_the_pip_command(monkeypatch, capsys, zarr_dataset: Path,  # type: ignore[no-untyped-def]
                                             tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "av", None)
    with pytest.raises(DatasetError, match=r"pip install 'cotrainctl\[lerobot\]'"):
        require_extra()
    code, _, err = cli(monkeypatch, capsys, "export-dataset", str(zarr_dataset), "-o",
                       str(tmp_path / "out"))
    assert code == 2 and "pip install 'cotrainctl[lerobot]'" in err
    assert not (tmp_path / "out").exists()


def test_export_refuses_a_folder_that_is_not_empty(monkeypatch, capsys, zarr_dataset: Path,  # type: ignore[no-untyped-def]
                                                   tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    code, _, err = cli(monkeypatch, capsys, "export-dataset", str(zarr_dataset), "-o", str(out))
    assert code == 2 and "already exists and is not empty" in err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    code, _, err = cli(monkeypatch, capsys, "export-dataset", "abcdef0", "-o",
                       str(tmp_path / "new"), "--store", str(tmp_path / "store"))
    assert code == 2 and "no cotrainctl store" in err and not (tmp_path / "store").exists()
    assert cli(monkeypatch, capsys, "store", "init", "--store", str(tmp_path / "store"))[0] == 0
    code, _, err = cli(monkeypatch, capsys, "export-dataset", "abcdef0", "-o",
                       str(tmp_path / "new"), "--store", str(tmp_path / "store"))
    assert code == 2 and "no task with id starting 'abcdef0'" in err


def test_zarr_import_with_image_size_makes_a_resized_copy(monkeypatch, capsys,  # type: ignore[no-untyped-def]
                                                          zarr_dataset: Path,
                                                          tmp_path: Path) -> None:
    source_before = _store_digest(zarr_dataset)
    code, out, err = cli(monkeypatch, capsys, "import", str(zarr_dataset), "--image-size", "24",
                         "--store", str(tmp_path / "store"))
    assert code == 0, err
    copy = Path(out.split("datasets.target.path: ")[1].strip())
    assert copy != zarr_dataset and copy.name == "episodes.zarr"
    original, resized = EpisodeDataset.open(zarr_dataset), EpisodeDataset.open(copy)
    assert resized.image_shape() == (24, 24, 3) and resized.attrs["image_size"] == 24
    np.testing.assert_array_equal(resized.arrays()["action"], original.arrays()["action"])
    expected = resize_crop(original.arrays()["wrist_camera"], (24, 24))
    np.testing.assert_array_equal(resized.arrays()["wrist_camera"], expected)
    assert _store_digest(zarr_dataset) == source_before


def test_reads_lerobots_default_av1_streams(monkeypatch, zarr_dataset: Path,  # type: ignore[no-untyped-def]
                                            tmp_path: Path) -> None:
    """LeRobot records AV1 (SVT-AV1, yuv420p, reordered frames): decoded in frame order."""
    import av

    from cotrainctl.data.lerobot import writer as lerobot_writer

    if "libsvtav1" not in av.codecs_available:
        pytest.skip("this PyAV build has no SVT-AV1 encoder")
    source = EpisodeDataset.open(zarr_dataset).arrays()
    big = tmp_path / "big.zarr"  # SVT-AV1 wants at least 64 pixels a side
    writer = EpisodeWriter(big, {})
    for start, stop in ((0, 20), (20, 37)):
        writer.add({k: (np.repeat(np.repeat(v[start:stop], 2, 1), 2, 2)
                        if k.endswith("camera") else v[start:stop]) for k, v in source.items()})
    monkeypatch.setattr(lerobot_writer, "VIDEO_CODEC", "libsvtav1")
    monkeypatch.setattr(lerobot_writer, "VIDEO_PIX_FMT", "yuv420p")
    monkeypatch.setattr(lerobot_writer, "VIDEO_OPTIONS", {})
    export_lerobot(EpisodeDataset.open(big), tmp_path / "av1", fps=30)
    convert_to_zarr(tmp_path / "av1", tmp_path / "back.zarr")
    _assert_same(EpisodeDataset.open(big), EpisodeDataset.open(tmp_path / "back.zarr"),
                 image_tolerance=4.0)
