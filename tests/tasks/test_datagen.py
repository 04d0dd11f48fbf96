import json
from pathlib import Path

import numpy as np
import pytest

from cotrainctl.data.episodes import EpisodeDataset, EpisodeWriter
from cotrainctl.errors import DatasetError
from cotrainctl.runners.base import WorkItem
from cotrainctl.tasks.base import InputArtifact, Resources
from cotrainctl.tasks.datagen import DatagenParams, DatagenTask
from cotrainctl.tasks.dataset_view import store_path
from cotrainctl.tasks.execute import build_context, run_inline
from cotrainctl.version import code_version

PARAMS = {"env": "sim", "expert": "planner", "seed": 4, "image_size": 16}


def generate(root: Path, shard: int, shard_size: int, task_id: str) -> Path:
    return run_inline("datagen", {**PARAMS, "shard": shard, "shard_size": shard_size}, root,
                      task_id=task_id)


def test_datagen_writes_store_stats_and_provenance(tmp_path) -> None:
    art = generate(tmp_path, 0, 2, "a")
    data = EpisodeDataset.open(art / "episodes.zarr")
    assert data.n_episodes == 2
    assert data.attrs["expert"] == "planner" and data.attrs["seed"] == 4
    assert data.attrs["episodes"] == [0, 2] and data.attrs["code_version"] == code_version()
    stats = json.loads((art / "stats.json").read_text())
    assert stats["episodes"] == 2 and stats["planned"] == 2 + stats["rejected"]
    assert stats["mean_length"] == pytest.approx(data.episode_lengths.mean())
    events = (tmp_path / "work" / "a" / "events.jsonl").read_text()
    assert '"name":"mean_path_length_m"' in events


def test_shards_are_prefix_consistent(tmp_path) -> None:
    whole = EpisodeDataset.open(generate(tmp_path, 0, 2, "whole") / "episodes.zarr")
    second = EpisodeDataset.open(generate(tmp_path, 1, 1, "second") / "episodes.zarr")
    for key in ("action", "overhead_camera", "slider_state"):
        np.testing.assert_array_equal(whole.episode(1)[key], second.episode(0)[key])


class _StopAfter:
    """Interrupts a run after ``n`` progress reports (a kill between episodes)."""

    def __init__(self, n: int) -> None:
        self.n = n

    def __call__(self, done, total, **info) -> None:
        if done >= self.n:
            raise KeyboardInterrupt


def test_interrupted_generation_resumes_after_finished_episodes(tmp_path) -> None:
    item = WorkItem(task_id="r", kind="datagen", params={**PARAMS, "shard": 0, "shard_size": 2},
                    inputs={}, workdir=str(tmp_path / "w"), artifact_dir=str(tmp_path / "a"),
                    log_path=str(tmp_path / "log"), resources=Resources())
    kind, params = DatagenTask(), DatagenParams(**item.params)
    ctx = build_context(item)
    ctx.progress = _StopAfter(1)  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        kind.run(params, ctx)
    partial = EpisodeDataset.open(tmp_path / "w" / "episodes.zarr")
    assert partial.n_episodes == 1
    first = partial.episode(0)["action"]
    kind.run(params, build_context(item))
    done = EpisodeDataset.open(tmp_path / "w" / "output.staging" / "episodes.zarr")
    assert done.n_episodes == 2
    np.testing.assert_array_equal(done.episode(0)["action"], first)


def test_datagen_params_are_strict() -> None:
    with pytest.raises(ValueError, match="shard_size"):
        DatagenParams(**{**PARAMS, "shard": 0, "shard_size": 0})
    with pytest.raises(ValueError, match="expert"):
        DatagenParams(**{**PARAMS, "expert": "robot", "shard": 0, "shard_size": 1})
    assert DatagenTask().resources(DatagenParams(**{**PARAMS, "shard": 0, "shard_size": 1})).cpus == 1


def _small_store(path: Path) -> Path:
    writer = EpisodeWriter(path, {"source": "robot"})
    n = 3
    writer.add({"state": np.zeros((n, 3)), "action": np.zeros((n, 2)),
                "overhead_camera": np.zeros((n, 8, 8, 3), np.uint8),
                "wrist_camera": np.zeros((n, 8, 8, 3), np.uint8)})
    return path


def _artifact(path: Path) -> InputArtifact:
    return InputArtifact(role="data", task_id="x", kind="import", params={}, path=path)


def test_import_reference_and_copy_leave_the_source_untouched(tmp_path) -> None:
    source = _small_store(tmp_path / "robot.zarr")
    before = sorted((p.relative_to(source), p.stat().st_mtime_ns) for p in source.rglob("*"))
    ref = run_inline("import", {"path": str(source)}, tmp_path, task_id="ref")
    assert store_path(_artifact(ref)) == source.resolve()
    copy = run_inline("import", {"path": str(source), "mode": "copy"}, tmp_path, task_id="copy")
    assert EpisodeDataset.open(store_path(_artifact(copy))).n_episodes == 1
    after = sorted((p.relative_to(source), p.stat().st_mtime_ns) for p in source.rglob("*"))
    assert before == after


def test_import_rejects_a_malformed_dataset(tmp_path) -> None:
    bad = tmp_path / "bad"
    bad.mkdir()
    with pytest.raises(DatasetError, match="not a zarr group|missing group"):
        run_inline("import", {"path": str(bad)}, tmp_path, task_id="bad")
    assert not (tmp_path / "artifacts" / "import" / "bad").exists()


def test_failed_demos_are_counted_and_never_saved(tmp_path, monkeypatch) -> None:
    from cotrainctl.errors import TaskError
    from cotrainctl.tasks import datagen

    monkeypatch.setattr(datagen, "MAX_ATTEMPTS", 3)
    # 0.3 s is too short for any push: every attempt fails and is rejected
    scenario = tmp_path / "hurry.yaml"
    scenario.write_text("extends: sim\nname: hurry\ntask: {time_limit_s: 0.3}\n")
    params = {"env": str(scenario), "expert": "planner", "seed": 0, "shard": 0,
              "shard_size": 1, "image_size": 8}
    with pytest.raises(TaskError, match="episode 0 failed 3 attempts"):
        run_inline("datagen", params, tmp_path, task_id="hurry")
    state = json.loads((tmp_path / "work" / "hurry" / "datagen_state.json").read_text())
    assert state["planned"] == 3 and state["rejected"] == 3
    assert sum(state["rejections"].values()) == 3 and state["lengths"] == []
    assert not (tmp_path / "artifacts" / "datagen" / "hurry").exists()


def test_bookkeeping_lost_in_a_kill_is_rebuilt_from_the_store(tmp_path) -> None:
    item = WorkItem(task_id="k", kind="datagen", params={**PARAMS, "shard": 0, "shard_size": 1},
                    inputs={}, workdir=str(tmp_path / "w"), artifact_dir=str(tmp_path / "a"),
                    log_path=str(tmp_path / "log"), resources=Resources())
    kind, params = DatagenTask(), DatagenParams(**item.params)
    kind.run(params, build_context(item))
    stats = json.loads((tmp_path / "w" / "output.staging" / "stats.json").read_text())
    (tmp_path / "w" / "datagen_state.json").unlink()  # as if killed right after the add
    kind.run(params, build_context(item))
    rebuilt = json.loads((tmp_path / "w" / "output.staging" / "stats.json").read_text())
    assert rebuilt["lengths"] == stats["lengths"]
    assert rebuilt["path_lengths_m"][0] == pytest.approx(stats["path_lengths_m"][0], rel=1e-4)


def test_a_store_folder_moved_whole_still_opens_its_dataset_views(tmp_path) -> None:
    root = tmp_path / "store"
    shards = [generate(root, k, 1, f"shard{k}") for k in range(2)]
    inputs = {f"shard{k:05d}": {"task_id": f"shard{k}", "kind": "datagen", "params": {},
                                "path": str(path)} for k, path in enumerate(shards)}
    run_inline("dataset", {"n_episodes": 2, "n_shards": 2}, root, task_id="view", inputs=inputs)
    view = json.loads((root / "artifacts" / "dataset" / "view" / "dataset.json").read_text())
    assert view["stores"] == ["datagen/shard0/episodes.zarr", "datagen/shard1/episodes.zarr"]
    moved = tmp_path / "moved"
    root.rename(moved)
    from cotrainctl.tasks.dataset_view import open_dataset

    artifact = InputArtifact(role="target", task_id="view", kind="dataset", params={},
                             path=moved / "artifacts" / "dataset" / "view")
    assert open_dataset(artifact).n_episodes == 2


def test_state_only_datasets_have_no_images_and_the_same_episodes(tmp_path) -> None:
    """``images: false`` (state-observation recipes) renders nothing; the episodes, drawn from
    the same stream, are the ones the rendering generator makes."""
    params = {**PARAMS, "shard": 0, "shard_size": 1}
    rendered = EpisodeDataset.open(run_inline("datagen", params, tmp_path, task_id="img")
                                   / "episodes.zarr")
    state = run_inline("datagen", {**params, "images": False}, tmp_path, task_id="noimg")
    data = EpisodeDataset.open(state / "episodes.zarr")
    assert "overhead_camera" not in data.keys and "wrist_camera" not in data.keys
    assert {"state", "slider_state", "action", "target"} <= set(data.keys)
    for key in ("state", "slider_state", "action"):
        np.testing.assert_array_equal(data.episode(0)[key], rendered.episode(0)[key])
    with pytest.raises(DatasetError, match="no camera images"):
        data.image_shape()


def test_streams_keep_target_and_sim_episodes_apart(tmp_path) -> None:
    """Same seed, same episode index, different env: different initial conditions."""
    target = run_inline("datagen", {**PARAMS, "env": "target", "shard": 0, "shard_size": 1,
                                    "images": False}, tmp_path, task_id="t")
    sim = run_inline("datagen", {**PARAMS, "shard": 0, "shard_size": 1, "images": False},
                     tmp_path, task_id="s")
    first = [EpisodeDataset.open(p / "episodes.zarr").episode(0)["slider_state"][0]
             for p in (target, sim)]
    assert not np.allclose(first[0], first[1])
    assert EpisodeDataset.open(sim / "episodes.zarr").attrs["stream"] == "sim"
