import json
import shutil

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from cotrainctl.errors import TaskError
from cotrainctl.tasks.execute import input_ref, run_inline
from cotrainctl.tasks.registry import get_kind
from cotrainctl.tasks.train import TrainParams
from cotrainctl.testing.inputs import training_inputs
from cotrainctl.train.checkpoint import load_policy, read_checkpoint

IMAGE = 40
#: a tiny policy shrunk to test size is not a preset, so the task runs the tiny preset itself
PARAMS = {"preset": "tiny", "strategy": "one_hot", "alpha": 0.5, "steps": 4, "batch_size": 4,
          "lr": 1e-3, "warmup_steps": 1, "checkpoints": 2, "device": "cpu"}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return training_inputs(tmp_path_factory.mktemp("datasets"), IMAGE)


def _events(root, task_id: str) -> list[dict]:
    lines = (root / "work" / task_id / "events.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines]


def test_train_task_publishes_checkpoints_and_metrics(tmp_path, inputs) -> None:
    out = run_inline("train", PARAMS, tmp_path, task_id="tr1", inputs=inputs)
    summary = json.loads((out / "policy.json").read_text())
    assert summary["checkpoints"] == [2, 4] and summary["latest"] == 4
    assert summary["data"] == {"target": "target-id", "sim": "sim-id", "test": "test-id"}
    assert summary["policy"]["image_size"] == IMAGE and summary["policy"]["crop_size"] == 35
    assert set(summary["metrics"]) == {"2", "4"}
    for name in ("2", "4", "latest"):
        assert sorted(p.name for p in (out / "checkpoints" / name).iterdir()) == [
            "checkpoint.json", "config.json", "policy.safetensors"]
    latest = read_checkpoint(out / "checkpoints" / "latest").ema_weights
    final = read_checkpoint(out / "checkpoints" / "4").ema_weights
    assert all(torch.equal(latest[k], final[k]) for k in final)
    events = _events(tmp_path, "tr1")
    metrics = {(e["name"], e["step"]) for e in events if e["type"] == "metric"}
    assert {("test_loss", 2), ("action_mse", 2), ("test_loss", 4), ("action_mse", 4),
            ("train_loss", 4)} <= metrics
    progress = json.loads((tmp_path / "work" / "tr1" / "progress.json").read_text())
    assert progress["done"] == 4 and {"loss", "samples_per_s"} <= set(progress["info"])
    policy = load_policy(out / "checkpoints" / "latest")
    rng = np.random.default_rng(0)
    obs = {"state": rng.uniform(0.4, 0.7, (2, 2, 3)).astype(np.float32),
           "target": np.zeros((2, 2, 3), np.float32),
           "overhead_camera": rng.integers(0, 255, (2, 2, IMAGE, IMAGE, 3), dtype=np.uint8),
           "wrist_camera": rng.integers(0, 255, (2, 2, IMAGE, IMAGE, 3), dtype=np.uint8)}
    assert policy.predict_action(obs).shape == (2, 16, 2)


def test_a_restarted_task_finishes_from_its_workdir(tmp_path, inputs) -> None:
    first = run_inline("train", PARAMS, tmp_path, task_id="again", inputs=inputs)
    weights = read_checkpoint(first / "checkpoints" / "latest").ema_weights
    metrics = json.loads((first / "policy.json").read_text())["metrics"]
    shutil.rmtree(first)  # as if killed after training, before publishing
    second = run_inline("train", PARAMS, tmp_path, task_id="again", inputs=inputs)
    again = read_checkpoint(second / "checkpoints" / "latest").ema_weights
    assert all(torch.equal(weights[k], again[k]) for k in weights)
    assert json.loads((second / "policy.json").read_text())["metrics"] == metrics


def test_finetune_task_continues_the_parent(tmp_path, inputs) -> None:
    parent = run_inline("train", {**PARAMS, "alpha": 0.0}, tmp_path, task_id="parent",
                        inputs={"sim": inputs["sim"], "test": inputs["test"]})
    child = run_inline("finetune", {"steps": 2, "lr": 1e-4, "batch_size": 4, "checkpoints": 1,
                                    "warmup_steps": 0, "device": "cpu"},
                       tmp_path, task_id="child",
                       inputs={"parent": input_ref("train", "parent", parent),
                               "target": inputs["target"], "test": inputs["test"]})
    summary = json.loads((child / "policy.json").read_text())
    assert summary["checkpoints"] == [2]
    assert summary["data"] == {"parent": "parent", "target": "target-id", "test": "test-id",
                               "parent_checkpoint": "latest"}
    assert summary["policy"] == json.loads((parent / "policy.json").read_text())["policy"]
    started = read_checkpoint(parent / "checkpoints" / "latest").ema_weights
    finished = read_checkpoint(child / "checkpoints" / "latest").ema_weights
    assert started.keys() == finished.keys()
    assert any(not torch.equal(started[k], finished[k]) for k in started)


def test_finetune_starts_from_the_checkpoint_the_evaluation_chose(tmp_path, inputs) -> None:
    parent = run_inline("train", {**PARAMS, "alpha": 0.0}, tmp_path, task_id="parent",
                        inputs={"sim": inputs["sim"], "test": inputs["test"]})
    assert (parent / "checkpoints" / "2").is_dir() and (parent / "checkpoints" / "4").is_dir()
    evaluation = tmp_path / "eval-out"
    evaluation.mkdir()
    (evaluation / "results.json").write_text(json.dumps({"best_checkpoint": 2}))
    child = run_inline("finetune", {"steps": 1, "lr": 1e-4, "batch_size": 4, "checkpoints": 1,
                                    "warmup_steps": 0, "device": "cpu"},
                       tmp_path, task_id="child",
                       inputs={"parent": input_ref("train", "parent", parent),
                               "selection": input_ref("eval", "eval", evaluation),
                               "target": inputs["target"], "test": inputs["test"]})
    assert json.loads((child / "policy.json").read_text())["data"]["parent_checkpoint"] == "2"
    (evaluation / "results.json").write_text("{}")
    with pytest.raises(TaskError, match="no results.json naming its best_checkpoint"):
        run_inline("finetune", {"steps": 1, "lr": 1e-4, "batch_size": 4, "checkpoints": 1,
                                "warmup_steps": 0, "device": "cpu"}, tmp_path, task_id="bad",
                   inputs={"parent": input_ref("train", "parent", parent),
                           "selection": input_ref("eval", "eval", evaluation),
                           "target": inputs["target"], "test": inputs["test"]})


def test_missing_inputs_are_named(tmp_path, inputs) -> None:
    with pytest.raises(TaskError, match="needs input.s. sim"):
        run_inline("train", PARAMS, tmp_path, task_id="bad",
                   inputs={"target": inputs["target"], "test": inputs["test"]})


def test_params_and_resources() -> None:
    with pytest.raises(ValueError, match="alpha"):
        TrainParams(**{**PARAMS, "alpha": 1.5})
    kind = get_kind("train")
    assert kind.resources(TrainParams(**PARAMS)).cpus == 2
    assert kind.resources(TrainParams(**PARAMS)).gpus == 0
    assert kind.resources(TrainParams(**{**PARAMS, "device": "cuda"})).gpus == 1
    assert get_kind("finetune").name == "finetune"


def test_down_dims_override_shapes_the_unet(tmp_path, inputs) -> None:
    params = {**PARAMS, "steps": 2, "checkpoints": 1, "down_dims": [32, 64, 128]}
    out = run_inline("train", params, tmp_path, task_id="narrow", inputs=inputs)
    summary = json.loads((out / "policy.json").read_text())
    assert summary["policy"]["down_dims"] == [32, 64, 128]
    policy = load_policy(out / "checkpoints" / "latest")
    assert policy.config.down_dims == (32, 64, 128)
    # the params refuse widths the U-Net cannot group, before anything runs
    with pytest.raises(ValidationError, match="down_dims must be positive multiples of 8"):
        run_inline("train", {**params, "down_dims": [12]}, tmp_path, task_id="bad-dims",
                   inputs=inputs)


def test_every_alpha_of_a_cell_shares_one_normalizer(tmp_path, inputs) -> None:
    """α = 1, 0.5 and 0 trained on the same cell fit one normalizer over target ∪ sim."""
    stats = {}
    for alpha in (1.0, 0.5, 0.0):
        out = run_inline("train", {**PARAMS, "alpha": alpha, "steps": 2, "checkpoints": 1},
                         tmp_path, task_id=f"norm{alpha}", inputs=inputs)
        stats[alpha] = read_checkpoint(out / "checkpoints" / "latest").normalizer.to_dict()
        data = json.loads((out / "policy.json").read_text())["data"]
        assert data == {"target": "target-id", "sim": "sim-id", "test": "test-id"}
    assert stats[1.0] == stats[0.5] == stats[0.0]
    # and it spans both datasets: wider than a fit on the target data alone
    from cotrainctl.data.episodes import EpisodeDataset
    from cotrainctl.data.normalizer import Normalizer

    def arrays(role: str) -> dict:
        return EpisodeDataset.open(inputs[role]["path"] + "/episodes.zarr").load(
            ["state", "target", "action"]).arrays()

    target_only = Normalizer.fit([arrays("target")], ["state", "target", "action"]).to_dict()
    both = Normalizer.fit([arrays("target"), arrays("sim")], ["state", "target", "action"])
    assert stats[1.0] == both.to_dict() != target_only


def _workspace_bounds() -> dict:
    from cotrainctl.sim.scenario import load_scenario
    from cotrainctl.sim.workspace import workspace_bounds

    return {key: {"min": list(low), "max": list(high)}
            for key, (low, high) in workspace_bounds(load_scenario("target")).items()}


def test_a_workspace_normalized_baseline_trains_on_its_dataset_alone(tmp_path, inputs) -> None:
    """α = 1 with only the target and test sets: the checkpoint's normalizer is the workspace
    one, and evaluation in the target scenario loads and rolls out that policy."""
    bounds = _workspace_bounds()
    params = {**PARAMS, "alpha": 1.0, "steps": 2, "checkpoints": 1, "normalizer_bounds": bounds}
    own = {role: inputs[role] for role in ("target", "test")}
    out = run_inline("train", params, tmp_path, task_id="ws1", inputs=own)
    assert json.loads((out / "policy.json").read_text())["data"] == {"target": "target-id",
                                                                    "test": "test-id"}
    normalizer = read_checkpoint(out / "checkpoints" / "latest").normalizer.to_dict()
    assert normalizer == {key: bounds[key] for key in ("state", "target", "action")}
    policy = load_policy(out / "checkpoints" / "latest")
    assert policy.normalizer.to_dict() == normalizer
    rng = np.random.default_rng(1)
    obs = {"state": rng.uniform(0.4, 0.7, (3, 2, 3)).astype(np.float32),
           "target": np.tile(np.float32([0.587, -0.0355, 0.0]), (3, 2, 1)),
           "overhead_camera": rng.integers(0, 255, (3, 2, IMAGE, IMAGE, 3), dtype=np.uint8),
           "wrist_camera": rng.integers(0, 255, (3, 2, IMAGE, IMAGE, 3), dtype=np.uint8)}
    actions = policy.predict_action(obs)
    # denoised samples are clipped to [-1, 1]: the actions stay on the table
    low, high = np.asarray(bounds["action"]["min"]), np.asarray(bounds["action"]["max"])
    assert actions.shape == (3, 16, 2)
    assert np.all(actions >= low - 1e-5) and np.all(actions <= high + 1e-5)
    evaluation = run_inline("eval", {"env": "target", "trials": 1, "time_limit_s": 1.0,
                                     "image_size": IMAGE, "prune": "none", "seed": 3,
                                     "checkpoints": "latest"},
                            tmp_path, task_id="ws1-eval",
                            inputs={"policy": input_ref("train", "ws1", out)})
    rows = (evaluation / "trials.jsonl").read_text().splitlines()
    assert len(rows) == 1 and json.loads(rows[0])["duration_s"] <= 1.0 + 1e-9


def test_workspace_sim_only_needs_no_target_data_and_shares_the_normalizer(tmp_path,
                                                                           inputs) -> None:
    bounds = _workspace_bounds()
    params = {**PARAMS, "steps": 2, "checkpoints": 1, "normalizer_bounds": bounds}
    stats = []
    for alpha, roles in ((0.0, ("sim", "test")), (0.5, ("target", "sim", "test"))):
        out = run_inline("train", {**params, "alpha": alpha}, tmp_path, task_id=f"ws{alpha}",
                         inputs={role: inputs[role] for role in roles})
        stats.append(read_checkpoint(out / "checkpoints" / "latest").normalizer.to_dict())
    assert stats[0] == stats[1] == {key: bounds[key] for key in ("state", "target", "action")}


def test_the_sweep_normalizer_is_fitted_on_its_inputs_whatever_the_alpha(tmp_path,
                                                                          inputs) -> None:
    """``train.normalizer: sweep``: α = 1 without the sim data, 0.5 with both, fitted alike on
    ``normalizer_target`` ∪ ``normalizer_sim`` (here the sim set twice: not the cell's data)."""
    from cotrainctl.data.episodes import EpisodeDataset
    from cotrainctl.data.normalizer import Normalizer

    reference = {"normalizer_target": inputs["sim"], "normalizer_sim": inputs["sim"]}
    stats = []
    for alpha, roles in ((1.0, ("target", "test")), (0.5, ("target", "sim", "test"))):
        out = run_inline("train", {**PARAMS, "alpha": alpha, "steps": 2, "checkpoints": 1},
                         tmp_path, task_id=f"sn{alpha}",
                         inputs={**{role: inputs[role] for role in roles}, **reference})
        stats.append(read_checkpoint(out / "checkpoints" / "latest").normalizer.to_dict())
    fields = ["state", "target", "action"]
    sim = EpisodeDataset.open(inputs["sim"]["path"] + "/episodes.zarr").load(fields).arrays()
    target = EpisodeDataset.open(inputs["target"]["path"] + "/episodes.zarr").load(
        fields).arrays()
    expected = Normalizer.fit([sim], fields).to_dict()
    assert stats[0] == stats[1] == expected
    assert expected != Normalizer.fit([target, sim], fields).to_dict()  # not the cell's fit


def test_normalizer_bounds_are_validated() -> None:
    with pytest.raises(ValueError, match="min <= max"):
        TrainParams(**{**PARAMS, "normalizer_bounds": {"action": {"min": [1, 0], "max": [0, 1]}}})
    with pytest.raises(ValueError, match="min <= max"):
        TrainParams(**{**PARAMS, "normalizer_bounds": {"action": {"min": [0], "max": [0, 1]}}})


def test_bounds_missing_a_normalized_field_are_a_task_error(tmp_path, inputs) -> None:
    params = {**PARAMS, "alpha": 1.0, "steps": 2, "checkpoints": 1,
              "normalizer_bounds": {"action": {"min": [0, 0], "max": [1, 1]}}}
    with pytest.raises(TaskError, match="no bounds for field 'state'"):
        run_inline("train", params, tmp_path, task_id="ws-bad",
                   inputs={role: inputs[role] for role in ("target", "test")})
