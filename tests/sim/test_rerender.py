"""Visual-only shifts re-render stored states instead of planning again (``render`` kind)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cotrainctl.data.episodes import EpisodeDataset
from cotrainctl.errors import TaskError
from cotrainctl.tasks.execute import input_ref, run_inline

GEN = {"env": "sim", "expert": "planner", "seed": 3, "image_size": 24, "shard": 0,
       "shard_size": 2}
SHIFTED = {"color_mean": 0.2, "camera_yaw": -0.39269908}


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("rerender")
    source = run_inline("datagen", {**GEN, "shifts": {}}, root, task_id="source")
    rendered = run_inline("render", {**GEN, "shifts": SHIFTED}, root, task_id="rendered",
                          inputs={"source": input_ref("datagen", "source", source)})
    direct = run_inline("datagen", {**GEN, "shifts": SHIFTED}, root, task_id="direct")
    return root, source, rendered, direct


def test_rendered_shard_keeps_the_states_and_changes_the_images(stores) -> None:
    _, source, rendered, _ = stores
    a = EpisodeDataset.open(source / "episodes.zarr")
    b = EpisodeDataset.open(rendered / "episodes.zarr")
    assert a.n_episodes == b.n_episodes == 2
    for index in range(2):
        ea, eb = a.episode(index), b.episode(index)
        for key in ("state", "slider_state", "action", "target"):
            assert ea[key].dtype == eb[key].dtype
            np.testing.assert_array_equal(ea[key], eb[key])
        for camera in ("overhead_camera", "wrist_camera"):
            assert eb[camera].shape == ea[camera].shape and eb[camera].dtype == np.uint8
            assert np.abs(ea[camera].astype(int) - eb[camera]).mean() > 1.0
    assert b.attrs["rendered_from"] == "source" and b.attrs["shifts"] == SHIFTED
    stats = json.loads((rendered / "stats.json").read_text())
    assert stats["rendered_from"] == "source" and stats["episodes"] == 2


def test_rendered_shard_is_what_generating_in_the_shifted_scenario_gives(stores) -> None:
    _, _, rendered, direct = stores
    b = EpisodeDataset.open(rendered / "episodes.zarr")
    c = EpisodeDataset.open(direct / "episodes.zarr")
    for index in range(2):
        eb, ec = b.episode(index), c.episode(index)
        np.testing.assert_array_equal(eb["action"], ec["action"])
        for camera in ("overhead_camera", "wrist_camera"):
            # states are stored as float32, so a pixel on an edge may round the other way
            same = np.mean(eb[camera] == ec[camera])
            assert same > 0.995, (camera, same)


def test_a_source_from_another_stream_is_refused(stores) -> None:
    root, source, _, _ = stores
    with pytest.raises(TaskError, match="matches none"):
        run_inline("render", {**GEN, "seed": 4, "shifts": SHIFTED}, root, task_id="wrong",
                   inputs={"source": input_ref("datagen", "source", source)})
