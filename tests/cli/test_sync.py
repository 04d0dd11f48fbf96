"""``cotrainctl sync SWEEP --to …``: a finished sweep into TensorBoard, MLflow and W&B, read back
with each library's own reader, offline (nothing is sent anywhere), twice without duplicates."""

from __future__ import annotations

import json
import math
import struct
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from cotrainctl.store.db import Store
from tests.report.fabricate import (
    EARLY_SUCCESSES,
    FILMED,
    LOG_EVERY,
    SUCCESSES,
    Fabricated,
    fabricate,
    train_loss,
)

TRIALS = 4  # per checkpoint, in the fabricated sweep


@pytest.fixture(autouse=True)
def offline(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """No tracker reaches the network or the user's home: W&B offline, HOME in tmp."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    for var in ("MLFLOW_TRACKING_URI", "MLFLOW_EXPERIMENT_NAME", "WANDB_PROJECT", "WANDB_DIR"):
        monkeypatch.delenv(var, raising=False)


@pytest.fixture
def fab(tmp_path) -> tuple[Path, Fabricated]:  # type: ignore[no-untyped-def]
    root = tmp_path / "store"
    return root, fabricate(Store.open(root))


def _cli(monkeypatch, capsys, *args: str) -> tuple[int, str]:  # type: ignore[no-untyped-def]
    from cotrainctl.cli import app as app_module

    monkeypatch.setattr(sys, "argv", ["cotrainctl", *args])
    code = app_module.handle_errors(app_module.build_app())
    return code, capsys.readouterr().err


def _expected(made: Fabricated, key: tuple[int, str]) -> dict[int, tuple[float, float]]:
    """Checkpoint step → (success rate, SE sqrt(p(1-p)/n)) of a fabricated cell's policy."""
    rates = {100: EARLY_SUCCESSES[key[1]] / TRIALS, 200: SUCCESSES[key[1]] / TRIALS}
    return {step: (p, math.sqrt(p * (1 - p) / TRIALS)) for step, p in rates.items()}


# -- TensorBoard ----------------------------------------------------------------------------
def _tb_runs(folder: Path) -> dict[str, dict[str, list[tuple[int, float]]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runs = {}
    for run in sorted(p for p in folder.iterdir() if p.is_dir()):
        events = EventAccumulator(str(run), size_guidance={"scalars": 0, "tensors": 0})
        events.Reload()
        runs[run.name] = {tag: [(e.step, e.value) for e in events.Scalars(tag)]
                          for tag in events.Tags()["scalars"]}
    return runs


def test_sync_to_tensorboard_one_run_per_policy_read_back(fab, monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("tensorboard")
    root, made = fab
    code, err = _cli(monkeypatch, capsys, "sync", "fab", "--to", "tensorboard",
                     "--store", str(root))
    assert code == 0, err
    assert "synced 6 runs of sweep 'fab' (2 videos) to tensorboard" in err
    folder = root / "trackers" / "tensorboard" / "fab"  # one folder per sweep
    first = _tb_runs(folder)
    assert len(first) == len(made.trains) == 6
    for key, train_id in made.trains.items():
        (name,) = [n for n in first if n.startswith(f"train-{train_id[:12]}_")]
        assert f"DS={key[0]}" in name and "DT=10" in name
        scalars = first[name]
        assert scalars["train/loss"] == [
            (s, pytest.approx(train_loss(key[1], s), rel=1e-6))
            for s in range(LOG_EVERY, 201, LOG_EVERY)]
        assert scalars["eval/test_loss"] == [(100, 0.5), (200, 0.25)]
        expected = _expected(made, key)
        assert [s for s, _ in scalars["eval/success_rate"]] == [100, 200]
        for step, value in scalars["eval/success_rate"]:
            assert value == pytest.approx(expected[step][0], rel=1e-6)
        for step, value in scalars["eval/success_se"]:
            assert value == pytest.approx(expected[step][1], rel=1e-6)
    # twice: the same points, not twice as many
    code, err = _cli(monkeypatch, capsys, "sync", "fab", "--to", "tensorboard",
                     "--store", str(root))
    assert code == 0, err
    assert _tb_runs(folder) == first
    assert all(len(list((folder / n).glob("events.out.tfevents.*"))) == 1 for n in first)


# -- MLflow ---------------------------------------------------------------------------------
def test_sync_to_mlflow_runs_params_and_metric_history(fab, tmp_path, monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    root, made = fab
    uri = f"sqlite:///{tmp_path / 'tracking' / 'mlflow.db'}"
    (tmp_path / "tracking").mkdir()
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)  # sync writes there without --out
    for _ in range(2):
        code, err = _cli(monkeypatch, capsys, "sync", "fab", "--to", "mlflow",
                         "--store", str(root))
        assert code == 0, err
    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("fab")  # the sweep's experiment
    runs = client.search_runs([experiment.experiment_id])
    assert len(runs) == 6  # one per policy, however often synced
    by_task = {run.data.tags["task_id"]: run for run in runs}
    assert set(by_task) == set(made.trains.values())
    for key, train_id in made.trains.items():
        run = by_task[train_id]
        assert run.info.status == "FINISHED"
        assert run.info.run_name.startswith(f"train-{train_id[:12]} ")
        assert run.data.params["sim_demos"] == str(key[0])
        assert run.data.params["target_demos"] == "10"
        assert run.data.params["alpha_label"] == key[1]
        assert run.data.params["steps"] == "200" and run.data.params["sweep"] == "fab"
        assert run.data.tags["seed"] == "0" and run.data.tags["strategy"] == "vanilla"
        history = {name: [(m.step, m.value) for m in client.get_metric_history(
            run.info.run_id, name)] for name in ("train/loss", "eval/success_rate",
                                                 "eval/success_se", "eval/action_mse")}
        assert [s for s, _ in history["train/loss"]] == [50, 100, 150, 200]
        assert history["eval/action_mse"] == [(100, 0.02), (200, 0.01)]
        expected = _expected(made, key)
        assert sorted(history["eval/success_rate"]) == [
            (s, pytest.approx(v[0])) for s, v in sorted(expected.items())]
        assert sorted(history["eval/success_se"]) == [
            (s, pytest.approx(v[1])) for s, v in sorted(expected.items())]
    # the filmed evaluation's videos are the run's artifacts
    filmed = by_task[made.trains[FILMED]]
    listed = [a.path for a in client.list_artifacts(filmed.info.run_id, "videos/200")]
    assert listed == ["videos/200/trial_0000.gif", "videos/200/trial_0001.gif"]


# -- W&B ------------------------------------------------------------------------------------
def _wandb_records(path: Path) -> Iterator[object]:
    """The records of an offline run's ``run-<id>.wandb`` file: W&B's LevelDB-style log (a
    7-byte header, 32 KiB blocks of chunks with a 7-byte header each) of protobuf records."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    assert data[:4] == b":W&B"
    pos, block, pending = 7, 32768, b""
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a chunk header: padding
            pos += block - pos % block
            continue
        _, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        chunk, pos = data[pos + 7:pos + 7 + length], pos + 7 + length
        if kind in (1, 4):  # full, or the last piece of a record
            record = pb.Record()
            record.ParseFromString(pending + chunk)
            pending = b""
            yield record
        elif kind in (2, 3):  # first and middle pieces
            pending += chunk


def _wandb_run(folder: Path) -> dict:
    (log,) = folder.glob("run-*.wandb")
    run: dict = {"history": [], "files": []}
    for record in _wandb_records(log):
        kind = record.WhichOneof("record_type")  # type: ignore[attr-defined]
        if kind == "run":
            r = record.run  # type: ignore[attr-defined]
            run.update(id=r.run_id, name=r.display_name, group=r.run_group, tags=list(r.tags),
                       config={c.key: json.loads(c.value_json) for c in r.config.update})
        elif kind == "history":
            run["history"].append({i.key or "/".join(i.nested_key): json.loads(i.value_json)
                                   for i in record.history.item})  # type: ignore[attr-defined]
        elif kind == "files":
            run["files"] += [f.path for f in record.files.files]  # type: ignore[attr-defined]
    return run


def test_sync_to_wandb_offline_run_folders(fab, tmp_path, monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("wandb")
    root, made = fab
    out = tmp_path / "wb"
    for _ in range(2):
        code, err = _cli(monkeypatch, capsys, "sync", "fab", "--to", "wandb",
                         "--store", str(root), "--out", str(out))
        assert code == 0, err
    folders = sorted((out / "wandb").glob("offline-run-*"))
    assert len(folders) == 6  # the second sync replaced the first's folders
    runs = {run["config"]["task_id"]: run for run in map(_wandb_run, folders)}
    assert set(runs) == set(made.trains.values())
    for key, train_id in made.trains.items():
        run = runs[train_id]
        assert run["group"] == "fab" and run["name"].startswith(f"train-{train_id[:12]} ")
        assert run["config"]["sim_demos"] == key[0] and run["config"]["seed"] == 0
        assert f"sim_demos={key[0]}" in run["tags"]
        steps = {row["_step"]: row for row in run["history"]}
        assert sorted(steps) == [50, 100, 150, 200]  # one row a step, in order
        assert steps[50]["train/loss"] == pytest.approx(train_loss(key[1], 50))
        for step, (rate, se) in _expected(made, key).items():
            assert steps[step]["eval/success_rate"] == pytest.approx(rate)
            assert steps[step]["eval/success_se"] == pytest.approx(se)
            assert steps[step]["eval/checkpoint_step"] == step
            assert steps[step]["eval/test_loss"] == {100: 0.5, 200: 0.25}[step]
    filmed = runs[made.trains[FILMED]]
    videos = [f for f in filmed["files"] if f.startswith("media/videos/")]
    assert len(videos) == 2 and all(f.endswith(".gif") for f in videos)
    assert {"videos/200/trial_0000/_type", "videos/200/trial_0001/_type"} <= set(
        next(row for row in filmed["history"] if row["_step"] == 200))


# -- refused -----------------------------------------------------------------------------------
def test_unknown_sweep_backend_or_package_is_exit_2(fab, monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    root, _ = fab
    code, err = _cli(monkeypatch, capsys, "sync", "nope", "--to", "tensorboard",
                     "--store", str(root))
    assert code == 2 and "no sweep named 'nope'" in err and "fab" in err
    code, err = _cli(monkeypatch, capsys, "sync", "fab", "--to", "neptune", "--store", str(root))
    assert code == 2 and "unknown tracker 'neptune'" in err
    monkeypatch.setitem(sys.modules, "wandb", None)  # as if not installed
    code, err = _cli(monkeypatch, capsys, "sync", "fab", "--to", "wandb", "--store", str(root))
    assert code == 2 and "pip install 'cotrainctl[wandb]'" in err
    assert "Traceback" not in err
    assert not (root / "trackers").exists()
