import numpy as np
import pytest
import zarr

from cotrainctl.data.episodes import EpisodeDataset, EpisodeWriter, split_episodes, validate_store
from cotrainctl.errors import DatasetError


def episode(n: int, value: float = 0.0, size: int = 8) -> dict[str, np.ndarray]:
    return {"state": np.full((n, 3), value), "slider_state": np.full((n, 3), value),
            "action": np.full((n, 2), value), "target": np.zeros((n, 3)),
            "overhead_camera": np.full((n, size, size, 3), int(value) % 256, np.uint8),
            "wrist_camera": np.zeros((n, size, size, 3), np.uint8)}


def test_round_trip(tmp_path) -> None:
    writer = EpisodeWriter(tmp_path / "d.zarr", {"env": "sim", "seed": 3})
    for i, n in enumerate((5, 3, 7)):
        writer.add(episode(n, float(i)))
    data = EpisodeDataset.open(tmp_path / "d.zarr")
    assert data.n_episodes == 3 and data.n_frames == 15
    np.testing.assert_array_equal(data.episode_lengths, [5, 3, 7])
    np.testing.assert_array_equal(data.episode(2)["state"], np.full((7, 3), 2.0, np.float32))
    assert data.arrays()["overhead_camera"].dtype == np.uint8
    assert data.attrs == {"env": "sim", "seed": 3}
    assert validate_store(tmp_path / "d.zarr")["image_shape"] == (8, 8, 3)


def test_append_mode_resumes_and_drops_a_half_written_episode(tmp_path) -> None:
    path = tmp_path / "d.zarr"
    writer = EpisodeWriter(path)
    writer.add(episode(4, 1.0))
    writer._arrays["state"].append(np.ones((3, 3), np.float32), axis=0)  # a crash mid-episode
    resumed = EpisodeWriter(path, mode="a")
    assert resumed.n_episodes == 1
    resumed.add(episode(2, 2.0))
    data = EpisodeDataset.open(path)
    np.testing.assert_array_equal(data.episode_lengths, [4, 2])
    np.testing.assert_array_equal(data.episode(1)["state"], np.full((2, 3), 2.0, np.float32))


def test_prefix_over_shards(tmp_path) -> None:
    for k in range(2):
        writer = EpisodeWriter(tmp_path / f"s{k}.zarr")
        writer.add(episode(3, 10.0 * k))
        writer.add(episode(2, 10.0 * k + 1))
    data = EpisodeDataset.open([tmp_path / "s0.zarr", tmp_path / "s1.zarr"], 3)
    np.testing.assert_array_equal(data.episode_lengths, [3, 2, 3])
    with pytest.raises(DatasetError, match="asked for 5 episodes, the stores hold only 4"):
        EpisodeDataset.open([tmp_path / "s0.zarr", tmp_path / "s1.zarr"], 5)


def test_split_by_episode_is_disjoint_and_seeded() -> None:
    train, val, test = split_episodes(20, [0.8, 0.1, 0.1], seed=1)
    assert len(train) + len(val) + len(test) == 20
    assert not set(train) & set(val) and not set(val) & set(test)
    np.testing.assert_array_equal(val, split_episodes(20, [0.8, 0.1, 0.1], seed=1)[1])


def _store(tmp_path, **overrides) -> str:
    path = tmp_path / "bad.zarr"
    EpisodeWriter(path).add(episode(4))
    root = zarr.open_group(str(path), mode="a")
    for key, value in overrides.items():
        group, name = key.split("/")
        del root[group][name]
        if value is not None:
            root[group].create_array(name, data=value)
    return str(path)


@pytest.mark.parametrize(("overrides", "message"), [
    ({"data/action": None}, "missing data/action"),
    ({"data/wrist_camera": np.zeros((4, 8, 8, 3), np.float32)}, "data/wrist_camera must be uint8"),
    ({"data/state": np.zeros((4, 2), np.float32)}, r"data/state must have shape \(N, 3\)"),
    ({"meta/episode_ends": np.array([3, 2])}, "strictly increasing"),
    ({"meta/episode_ends": np.array([5])}, r"data/\w+ has 4 frames, meta/episode_ends says 5"),
    ({"data/overhead_camera": np.zeros((4, 8, 8), np.uint8)}, r"must be \(N, H, W, 3\) images"),
])
def test_validation_names_the_problem(tmp_path, overrides, message) -> None:
    path = _store(tmp_path, **overrides)
    with pytest.raises(DatasetError, match=message):
        validate_store(path)


def test_validation_of_missing_and_non_zarr_paths(tmp_path) -> None:
    with pytest.raises(DatasetError, match="no such dataset"):
        validate_store(tmp_path / "nope.zarr")
    (tmp_path / "plain").mkdir()
    with pytest.raises(DatasetError, match="not a zarr group|missing group"):
        validate_store(tmp_path / "plain")
