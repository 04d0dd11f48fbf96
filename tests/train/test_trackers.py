"""Experiment trackers: real TensorBoard files from a real training, chosen per run without
changing a task id, refused before anything is written when unknown or not installed."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from cotrainctl.errors import UsageError
from cotrainctl.tasks.execute import run_inline
from cotrainctl.testing.inputs import training_inputs
from cotrainctl.train.trackers import (
    SWEEP_ENV,
    TRACKERS_ENV,
    TrackerError,
    check_trackers,
    parse_trackers,
    resolve_trackers,
)

#: a tiny state policy: 6 steps, a train-loss point every 2, checkpoints at 3 and 6
PARAMS = {"preset": "tiny", "observations": "state", "down_dims": [16, 32], "alpha": 0.5,
          "steps": 6, "batch_size": 4, "lr": 1e-3, "warmup_steps": 1, "checkpoints": 2,
          "device": "cpu", "log_every": 2}
TRAIN_TAGS = {"train/loss", "train/lr", "train/grad_norm", "train/steps_per_s",
              "train/samples_per_s"}
EVAL_TAGS = {"eval/test_loss", "eval/action_mse", "eval/stand_still_mse", "eval/test_loss_se"}


@pytest.fixture(autouse=True)
def _offline(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """No tracker writes into the user's home or reaches the network (W&B offline; MLflow
    writes into each work folder unless MLFLOW_TRACKING_URI, which is cleared, says else)."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("WANDB_SILENT", "true")
    for var in ("MLFLOW_TRACKING_URI", "WANDB_MODE", "WANDB_API_KEY"):
        monkeypatch.delenv(var, raising=False)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):  # type: ignore[no-untyped-def]
    return training_inputs(tmp_path_factory.mktemp("datasets"), 8)


def _scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runs = [p for p in folder.iterdir() if p.is_dir()]
    assert len(runs) == 1, runs
    events = EventAccumulator(str(runs[0]), size_guidance={"scalars": 0})
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)]
            for tag in events.Tags()["scalars"]}


def _store_metrics(root: Path, task_id: str) -> dict[tuple[str, int], float]:
    lines = (root / "work" / task_id / "events.jsonl").read_text().splitlines()
    return {(e["name"], e["step"]): e["value"] for e in map(json.loads, lines)
            if e["type"] == "metric"}


def test_a_training_writes_tensorboard_scalars_beside_its_checkpoints(
        tmp_path, inputs, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("tensorboard")
    monkeypatch.setenv(TRACKERS_ENV, "tensorboard")
    monkeypatch.setenv(SWEEP_ENV, "tracked")
    run_inline("train", PARAMS, tmp_path, task_id="tb1", inputs=inputs)
    workdir = tmp_path / "work" / "tb1"
    assert (workdir / "checkpoints").is_dir()
    (run,) = (workdir / "tb").iterdir()
    # named by the task and the cell's coordinates (α, |D_T|, |D_S|, seed, strategy)
    assert run.name == "train-tb1_a=0.5_DT=2_DS=2_seed=0_vanilla"
    scalars = _scalars(workdir / "tb")
    assert TRAIN_TAGS | EVAL_TAGS <= set(scalars)
    assert [step for step, _ in scalars["train/loss"]] == [2, 4, 6]
    assert [step for step, _ in scalars["train/grad_norm"]] == [2, 4, 6]
    assert [step for step, _ in scalars["eval/test_loss"]] == [3, 6]
    # the tracker shows what the store records (the store stays the source of truth)
    store = _store_metrics(tmp_path, "tb1")
    for step, value in scalars["train/loss"]:
        assert value == pytest.approx(store[("train_loss", step)], rel=1e-6)
    for step, value in scalars["eval/action_mse"]:
        assert value == pytest.approx(store[("action_mse", step)], rel=1e-6)
    assert all(value > 0 for _, value in scalars["train/grad_norm"])
    lr = dict(scalars["train/lr"])  # the rate step 2 ran with (the peak), then cosine decay
    assert lr[2] == pytest.approx(1e-3, rel=1e-6) and lr[6] < lr[4] < lr[2]
    # nothing of the tracker is published: the task's outputs are the same without it
    published = tmp_path / "artifacts" / "train" / "tb1"
    assert not any("tfevents" in p.name for p in published.rglob("*"))


def test_a_finetuning_is_tracked_too(tmp_path, inputs, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("tensorboard")
    from cotrainctl.tasks.execute import input_ref

    monkeypatch.delenv(TRACKERS_ENV, raising=False)
    parent = run_inline("train", {**PARAMS, "steps": 2, "checkpoints": 1}, tmp_path,
                        task_id="parent", inputs=inputs)
    monkeypatch.setenv(TRACKERS_ENV, "tensorboard")
    run_inline("finetune", {"steps": 2, "lr": 1e-4, "batch_size": 4, "checkpoints": 1,
                            "warmup_steps": 0, "device": "cpu", "log_every": 1},
               tmp_path, task_id="child",
               inputs={"parent": input_ref("train", "parent", parent),
                       "target": inputs["target"], "test": inputs["test"]})
    assert not (tmp_path / "work" / "parent" / "tb").exists()
    (run,) = (tmp_path / "work" / "child" / "tb").iterdir()
    assert run.name == "finetune-child_a=1_DT=2_seed=0"
    scalars = _scalars(tmp_path / "work" / "child" / "tb")
    assert [step for step, _ in scalars["train/loss"]] == [1, 2]
    assert [step for step, _ in scalars["eval/test_loss"]] == [2]


def test_log_every_gives_a_short_run_a_curve_and_no_tracker_writes_nothing(
        tmp_path, inputs, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.delenv(TRACKERS_ENV, raising=False)
    run_inline("train", {**PARAMS, "log_every": 1, "steps": 3, "checkpoints": 1}, tmp_path,
               task_id="plain", inputs=inputs)
    store = _store_metrics(tmp_path, "plain")
    assert sorted(step for name, step in store if name == "train_loss") == [1, 2, 3]
    workdir = tmp_path / "work" / "plain"
    assert not any((workdir / name).exists() for name in ("tb", "mlruns", "wandb"))


def test_tracker_names() -> None:
    assert parse_trackers("tensorboard, mlflow") == ["tensorboard", "mlflow"]
    assert parse_trackers(["wandb", "tensorboard,wandb"]) == ["wandb", "tensorboard"]
    assert parse_trackers("none") == parse_trackers("") == parse_trackers(None) == []
    with pytest.raises(TrackerError, match="unknown tracker 'tensorbored'; known: mlflow, "
                                           "tensorboard, wandb"):
        parse_trackers("tensorbored")
    with pytest.raises(TrackerError, match="cannot be combined"):
        parse_trackers("none,wandb")
    # --tracker wins over the environment, which wins over the profile
    env = {TRACKERS_ENV: "none"}
    assert resolve_trackers(None, {}, ("tensorboard",)) == ["tensorboard"]
    assert resolve_trackers(None, env, ("tensorboard",)) == []
    assert resolve_trackers(["tensorboard"], env, None) == ["tensorboard"]


def test_a_missing_package_names_the_extra(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setitem(sys.modules, "wandb", None)  # as if not installed
    with pytest.raises(TrackerError, match=r"tracker 'wandb' needs the 'wandb' package, which "
                                           r"is not installed: pip install 'cotrainctl\[wandb\]'"):
        check_trackers("wandb")


# -- the choice reaches the tasks, and leaves their ids alone ---------------------------------
RECIPE = """\
name: tracked
policy: {preset: tiny, observations: state, down_dims: [16, 32]}
train: {steps: 4, batch_size: 4, lr: 1.0e-3, warmup_steps: 1, checkpoints: 2, device: cpu}
datasets:
  target: {path: DIR/target}
  sim: {path: DIR/sim}
  test: {path: DIR/test}
sweep:
  alpha: [0.5]
eval: null
"""


@pytest.fixture
def recipe(tmp_path, inputs) -> Path:  # type: ignore[no-untyped-def]
    for role, ref in inputs.items():
        (tmp_path / role).symlink_to(Path(ref["path"]) / "episodes.zarr")
    path = tmp_path / "tracked.yaml"
    path.write_text(RECIPE.replace("DIR", str(tmp_path)))
    return path


def test_selecting_trackers_leaves_the_task_ids_unchanged(recipe, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from cotrainctl import run_sweep

    monkeypatch.delenv(TRACKERS_ENV, raising=False)
    plain = run_sweep(recipe, dry_run=True).task_ids
    assert run_sweep(recipe, dry_run=True, trackers=["tensorboard"]).task_ids == plain
    monkeypatch.setenv(TRACKERS_ENV, "tensorboard")
    assert run_sweep(recipe, dry_run=True).task_ids == plain
    # log_every at its default keeps the ids; another value is part of the trainings' ids
    assert run_sweep(recipe, dry_run=True, overrides=["train.log_every=50"]).task_ids == plain
    other = run_sweep(recipe, dry_run=True, overrides=["train.log_every=1"])
    train = next(s for s in other.plan.tasks.values() if s.kind == "train")
    assert train.params["log_every"] == 1 and train.id not in plain


def test_the_local_runner_hands_the_choice_to_its_workers(tmp_path, recipe, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("tensorboard")
    from cotrainctl import run_sweep

    monkeypatch.delenv(TRACKERS_ENV, raising=False)

    profile = tmp_path / "runner.yaml"  # the choice comes from the profile here
    profile.write_text("type: local\ncpus: 1\ntrackers: [tensorboard]\n")
    outcome = run_sweep(recipe, store=tmp_path / "store", profile=profile,
                        overrides=["train.log_every=2"])
    assert outcome.exit_code == 0, outcome.events
    (train,) = [s.id for s in outcome.plan.tasks.values() if s.kind == "train"]
    scalars = _scalars(tmp_path / "store" / "work" / train / "tb")
    assert [step for step, _ in scalars["train/loss"]] == [2, 4]
    assert [step for step, _ in scalars["eval/test_loss"]] == [2, 4]


def test_a_tiny_sweep_with_all_three_trackers_writes_runs_each_library_reads_back(
        tmp_path, recipe, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The three trackers at once on a real sweep (local runner, real training tasks)."""
    for package in ("tensorboard", "mlflow", "wandb"):
        pytest.importorskip(package)
    from mlflow.tracking import MlflowClient

    from cotrainctl import run_sweep

    monkeypatch.delenv(TRACKERS_ENV, raising=False)
    profile = tmp_path / "runner.yaml"
    profile.write_text("type: local\ncpus: 1\ntrackers: [tensorboard, mlflow, wandb]\n")
    outcome = run_sweep(recipe, store=tmp_path / "store", profile=profile,
                        overrides=["train.log_every=2"])
    assert outcome.exit_code == 0, outcome.events
    (train,) = [s.id for s in outcome.plan.tasks.values() if s.kind == "train"]
    workdir = tmp_path / "store" / "work" / train
    assert [step for step, _ in _scalars(workdir / "tb")["train/loss"]] == [2, 4]
    client = MlflowClient(tracking_uri=f"sqlite:///{workdir / 'mlruns' / 'mlflow.db'}")
    run = client.get_run((workdir / "mlruns" / "run_id").read_text())
    assert run.info.status == "FINISHED"
    assert [m.step for m in client.get_metric_history(run.info.run_id, "train/loss")] == [2, 4]
    (offline,) = (workdir / "wandb").glob("offline-run-*")
    assert list(offline.glob("run-*.wandb"))


def test_the_slurm_runner_exports_the_choice_into_its_jobs(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from cotrainctl.runners.slurm import SlurmRunner

    runner = SlurmRunner.from_profile({"type": "slurm", "setup": ["module load cuda"],
                                       "trackers": "mlflow"}, tmp_path)
    assert runner.profile.trackers == ("mlflow",)
    runner.set_task_env({TRACKERS_ENV: "tensorboard,wandb", SWEEP_ENV: "my sweep"})
    assert runner.setup_lines() == [f"export {SWEEP_ENV}='my sweep'",
                                    f"export {TRACKERS_ENV}=tensorboard,wandb",
                                    "module load cuda"]


# -- refused before anything is written -----------------------------------------------------
def _cli(monkeypatch, capsys, *args: str) -> tuple[int, str]:  # type: ignore[no-untyped-def]
    from cotrainctl.cli import app as app_module

    monkeypatch.setattr(sys, "argv", ["cotrainctl", *args])
    code = app_module.handle_errors(app_module.build_app())
    return code, capsys.readouterr().err


def test_unknown_or_missing_trackers_are_exit_2_before_the_store_is_made(
        tmp_path, recipe, monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    store = tmp_path / "store"
    monkeypatch.delenv(TRACKERS_ENV, raising=False)
    code, err = _cli(monkeypatch, capsys, "run", str(recipe), "--store", str(store),
                     "--tracker", "tensorbored")
    assert code == 2 and "unknown tracker 'tensorbored'" in err
    monkeypatch.setitem(sys.modules, "mlflow", None)  # as if not installed
    code, err = _cli(monkeypatch, capsys, "run", str(recipe), "--store", str(store),
                     "--tracker", "mlflow")
    assert code == 2 and "pip install 'cotrainctl[mlflow]'" in err
    assert "Traceback" not in err
    monkeypatch.setenv(TRACKERS_ENV, "mlflow")  # the environment is checked the same way
    code, err = _cli(monkeypatch, capsys, "run", str(recipe), "--store", str(store))
    assert code == 2 and "pip install 'cotrainctl[mlflow]'" in err
    monkeypatch.delenv(TRACKERS_ENV)
    profile = tmp_path / "bad.yaml"
    profile.write_text("type: local\ntrackers: [tensorbored]\n")
    code, err = _cli(monkeypatch, capsys, "run", str(recipe), "--store", str(store),
                     "--runner", str(profile))
    assert code == 2 and "unknown tracker 'tensorbored'" in err
    code, err = _cli(monkeypatch, capsys, "run", str(recipe), "--dry-run", "--tracker", "x")
    assert code == 2 and "unknown tracker 'x'" in err
    assert not store.exists()


def test_run_sweep_refuses_them_too(tmp_path, recipe, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from cotrainctl import run_sweep

    monkeypatch.setitem(sys.modules, "wandb", None)
    with pytest.raises(UsageError, match=r"cotrainctl\[wandb\]"):
        run_sweep(recipe, store=tmp_path / "store", trackers=["wandb"])
    assert not (tmp_path / "store").exists()


# -- the other backends, where their packages are installed -----------------------------------
def _train_with(tmp_path: Path, inputs, monkeypatch, name: str) -> Path:  # type: ignore[no-untyped-def]
    monkeypatch.setenv(TRACKERS_ENV, name)
    monkeypatch.setenv(SWEEP_ENV, "tracked")
    run_inline("train", {**PARAMS, "steps": 4}, tmp_path, task_id=name, inputs=inputs)
    return tmp_path / "work" / name


def test_mlflow_writes_a_local_run(tmp_path, inputs, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    for var in ("MLFLOW_TRACKING_URI", "MLFLOW_EXPERIMENT_NAME"):
        monkeypatch.delenv(var, raising=False)
    workdir = _train_with(tmp_path, inputs, monkeypatch, "mlflow")
    client = MlflowClient(tracking_uri=f"sqlite:///{workdir / 'mlruns' / 'mlflow.db'}")
    run = client.get_run((workdir / "mlruns" / "run_id").read_text())
    assert run.info.status == "FINISHED" and run.data.tags["alpha"] == "0.5"
    assert client.get_experiment(run.info.experiment_id).name == "tracked"
    assert [m.step for m in client.get_metric_history(run.info.run_id, "train/loss")] == [2, 4]


def test_wandb_writes_an_offline_run(tmp_path, inputs, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("wandb")
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.setenv("WANDB_DIR", str(tmp_path / "elsewhere"))  # the work folder wins
    workdir = _train_with(tmp_path, inputs, monkeypatch, "wandb")
    (run,) = (workdir / "wandb").glob("offline-run-*")
    assert list(run.glob("run-*.wandb"))


# -- resuming --------------------------------------------------------------------------------
class _Interrupt(Exception):
    pass


def test_a_resumed_training_continues_its_curves_and_its_weights(
        tmp_path, micro_config, train_data) -> None:  # type: ignore[no-untyped-def]
    """Tracking changes no weight, and a new attempt purges what the crashed one logged past
    its last saved state (steps 6 and 7 here) instead of doubling the curve back."""
    pytest.importorskip("tensorboard")
    import torch

    from cotrainctl.train.config import TrainerConfig
    from cotrainctl.train.trackers import TensorBoardTracker
    from cotrainctl.train.trainer import Trainer

    config = TrainerConfig(steps=8, batch_size=4, lr=1e-3, alpha=0.5, warmup_steps=3,
                           checkpoints=2, save_every=5, log_every=1, test_samples=4,
                           device="cpu")
    policy = micro_config()
    straight = Trainer(policy, config, train_data, tmp_path / "plain")
    straight.run()

    def interrupt(progress) -> None:  # type: ignore[no-untyped-def]
        if progress.step == 7:
            raise _Interrupt

    work = tmp_path / "tracked"
    first = TensorBoardTracker(work)
    first.start("run", {"alpha": 0.5}, {"seed": "0"})
    with pytest.raises(_Interrupt):
        Trainer(policy, config, train_data, work, on_progress=interrupt, tracker=first).run()
    first.finish(failed=True)
    assert [step for step, _ in _scalars(work / "tb")["train/loss"]] == [1, 2, 3, 4, 5, 6]
    second = TensorBoardTracker(work)
    second.start("run", {"alpha": 0.5}, {"seed": "0"})
    resumed = Trainer(policy, config, train_data, work, tracker=second)
    resumed.run()
    second.finish()
    scalars = _scalars(work / "tb")
    assert [step for step, _ in scalars["train/loss"]] == [1, 2, 3, 4, 5, 6, 7, 8]
    assert [step for step, _ in scalars["eval/test_loss"]] == [4, 8]
    weights, again = straight.ema.averaged.state_dict(), resumed.ema.averaged.state_dict()
    assert all(torch.equal(weights[k], again[k]) for k in weights)


# -- an evaluation's results reach the policy's live run --------------------------------------
PER_CHECKPOINT = {"3": {"n": 4, "successes": 1}, "6": {"n": 4, "successes": 3}}


def _live_run(tracker_class, workdir: Path) -> None:  # type: ignore[no-untyped-def]
    """What a training leaves in its work folder: a run with a loss curve, finished."""
    tracker = tracker_class(workdir)
    tracker.start("train-abc a=0.5", {"alpha": 0.5}, {"task_id": "abc", "kind": "train"})
    for step in (2, 4, 6):
        tracker.log_scalars(step, {"train/loss": 1.0 / step})
    tracker.finish()


def _gif(path: Path) -> Path:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    frames = [Image.new("RGB", (8, 8), (i * 40, 0, 0)) for i in range(3)]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=100)
    return path


def test_an_evaluation_logs_success_and_se_into_the_training_run(
        tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """TensorBoard: an extra event file in the training's run, replaced when the evaluation
    runs again (a retry), the training's curve untouched."""
    pytest.importorskip("tensorboard")
    from cotrainctl.train.trackers import TensorBoardTracker, log_evaluation

    work = tmp_path / "work" / "abc"
    _live_run(TensorBoardTracker, work)
    for _ in range(2):
        assert log_evaluation(["tensorboard"], work, PER_CHECKPOINT) == ["tensorboard"]
    scalars = _scalars(work / "tb")
    assert [step for step, _ in scalars["train/loss"]] == [2, 4, 6]
    assert scalars["eval/success_rate"] == [(3, 0.25), (6, 0.75)]
    se = dict(scalars["eval/success_se"])
    assert se[3] == pytest.approx((0.25 * 0.75 / 4) ** 0.5) == se[6]
    # no live run of that tracker (trained without it, or its work folder deleted): left out
    assert log_evaluation(["tensorboard"], tmp_path / "work" / "other", PER_CHECKPOINT) == []


def test_an_evaluation_logs_into_the_mlflow_run_of_its_training(
        tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    from cotrainctl.train.trackers import MlflowTracker, VideoFile, log_evaluation

    for var in ("MLFLOW_TRACKING_URI", "MLFLOW_EXPERIMENT_NAME"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    work = tmp_path / "work" / "abc"
    _live_run(MlflowTracker, work)
    video = VideoFile(6, "6", 0, _gif(tmp_path / "eval" / "videos" / "6" / "trial_0000.gif"))
    for _ in range(2):  # a retried evaluation logs no point twice
        assert log_evaluation(["mlflow"], work, PER_CHECKPOINT, videos=[video],
                              best_checkpoint=6) == ["mlflow"]
    client = MlflowClient(tracking_uri=f"sqlite:///{work / 'mlruns' / 'mlflow.db'}")
    run_id = (work / "mlruns" / "run_id").read_text()
    history = [(m.step, m.value) for m in client.get_metric_history(run_id, "eval/success_rate")]
    assert sorted(history) == [(3, 0.25), (6, 0.75)]
    assert len(client.get_metric_history(run_id, "eval/success_se")) == 2
    assert client.get_run(run_id).data.tags["summary.best_checkpoint"] == "6"
    assert [a.path for a in client.list_artifacts(run_id, "videos/6")] == [
        "videos/6/trial_0000.gif"]


def test_an_evaluation_resumes_the_wandb_run_of_its_training(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Offline, the resumed run is a second folder of the training's run id, which ``wandb
    sync`` uploads after the first (W&B's resumed runs)."""
    pytest.importorskip("wandb")
    from cotrainctl.train.trackers import WandbTracker, log_evaluation

    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    work = tmp_path / "work" / "abc"
    _live_run(WandbTracker, work)
    (trained,) = (work / "wandb").glob("offline-run-*")
    assert log_evaluation(["wandb"], work, PER_CHECKPOINT) == ["wandb"]
    folders = sorted((work / "wandb").glob("offline-run-*"))
    assert len(folders) == 2
    run_id = trained.name.split("-", 3)[3]
    assert all(f.name.endswith(f"-{run_id}") for f in folders)
    resumed = next(f for f in folders if f != trained)
    assert list(resumed.glob(f"run-{run_id}.wandb"))
