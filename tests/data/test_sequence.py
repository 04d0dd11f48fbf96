import numpy as np
import pytest

from cotrainctl.data.sequence import SequenceSampler, WindowData, split_samplers


def _data(lengths: list[int]) -> WindowData:
    n = sum(lengths)
    frame = np.arange(n, dtype=np.float32)
    return WindowData(arrays={"action": np.stack([frame, -frame], axis=1),
                              "image": np.arange(n, dtype=np.uint8)[:, None]},
                      episode_ends=np.cumsum(lengths))


def test_window_count_matches_padding_rule() -> None:
    lengths = [10, 4, 25]
    sampler = SequenceSampler(_data(lengths), horizon=16, pad_before=1, pad_after=7)
    assert len(sampler) == sum(max(0, n + 1 + 7 - 16 + 1) for n in lengths)


def test_windows_pad_with_edge_frames_of_their_own_episode() -> None:
    data = _data([10, 12])
    sampler = SequenceSampler(data, horizon=16, pad_before=1, pad_after=7)
    first = sampler.sample([0], ["action"])["action"][0, :, 0]
    np.testing.assert_array_equal(first[:3], [0, 0, 1])
    last = sampler.sample([len(sampler) - 1], ["action"])["action"][0, :, 0]
    assert last[-1] == 21 and np.all(last[-8:] == 21)  # repeats the last frame
    for window in range(len(sampler)):
        frames = sampler.sample([window], ["action"])["action"][0, :, 0]
        assert np.all(frames < 10) or np.all(frames >= 10)  # never crosses episodes


def test_first_k_keys_hold_only_the_observation_frames() -> None:
    sampler = SequenceSampler(_data([20]), horizon=16, pad_before=1, pad_after=7,
                              first_k={"image": 2})
    batch = sampler.sample(np.array([3, 4]))
    assert batch["action"].shape == (2, 16, 2)
    assert batch["image"].shape == (2, 2, 1)
    np.testing.assert_array_equal(batch["image"][:, :, 0], batch["action"][:, :2, 0])


def test_split_by_episode_is_disjoint_and_complete() -> None:
    data = _data([8] * 10)
    train, val, test = split_samplers(data, [0.6, 0.2, 0.2], seed=0, horizon=4, pad_before=1,
                                      pad_after=3)
    groups = [set(s.episodes.tolist()) for s in (train, val, test)]
    assert set().union(*groups) == set(range(10))
    assert sum(len(g) for g in groups) == 10
    assert len(groups[1]) == 2 and len(groups[2]) == 2


def test_out_of_range_inputs_are_errors() -> None:
    data = _data([8])
    with pytest.raises(ValueError, match="episode indices"):
        SequenceSampler(data, horizon=4, episodes=[3])
    with pytest.raises(IndexError):
        SequenceSampler(data, horizon=4).sample([100])
