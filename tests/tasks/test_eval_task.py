"""The ``eval`` kind end to end in process: rounds, pruning, records, resume, videos."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluate"))

from eval_toy_env import HOME, ToyEnvFactory, push_to_goal_waypoints  # noqa: E402

from cotrainctl.evaluate.scripted import HoldPolicy, WaypointPolicy  # noqa: E402
from cotrainctl.tasks.eval import EvalParams, EvalTask  # noqa: E402
from cotrainctl.tasks.execute import input_ref, run_inline  # noqa: E402
from cotrainctl.tasks.registry import register  # noqa: E402

ICS = [(0.45, -0.05, 0.0), (0.70, -0.12, 0.0), (0.55, -0.20, 0.0), (0.66, 0.02, 0.0),
       (0.5, -0.25, 0.0), (0.62, -0.06, 0.0), (0.48, -0.15, 0.0), (0.72, -0.05, 0.0)]
#: trials each (checkpoint, trial) started, across runs of the test kind
STARTED: list[tuple[str, int]] = []
CRASH_AT: dict[str, int] = {}


class RecordingPolicy:
    """Wraps a scripted policy; notes the trials it is asked about, can fail on a chosen one."""

    def __init__(self, name: str, inner) -> None:
        self.name, self.inner = name, inner
        self.n_obs_steps, self.n_action_steps = inner.n_obs_steps, inner.n_action_steps

    def assign_rows(self, trials, steps) -> None:
        for trial, step in zip(trials, steps, strict=True):
            if step == 0:
                if CRASH_AT.get(self.name) == trial:
                    raise RuntimeError(f"interrupted at trial {trial}")
                STARTED.append((self.name, trial))
        self.inner.assign_rows(trials, steps)

    def predict_action(self, obs, **kwargs):
        return self.inner.predict_action(obs, **kwargs)


class ToyEvalTask(EvalTask):
    """The real kind with its two seams pointed at the kinematic world and scripted policies."""

    name = "eval_toy"

    def load_policy(self, checkpoint_dir: Path, device: str):
        step = checkpoint_dir.name
        if step == "100":
            return RecordingPolicy(step, HoldPolicy())
        waypoints = {i: push_to_goal_waypoints(ic[:2]) for i, ic in enumerate(ICS)}
        return RecordingPolicy(step, WaypointPolicy(waypoints, start_xy=HOME, speed_m_s=0.15))

    def env_factory(self, params: EvalParams):
        return ToyEnvFactory(image_size=params.image_size, time_limit_s=params.time_limit_s)

    def initial_conditions(self, params: EvalParams):
        return ICS[:params.trials]

    def video_goal(self, params: EvalParams):
        return (0.587, -0.0355, 0.0), "T"


@pytest.fixture(autouse=True)
def toy_kind():
    register(ToyEvalTask)
    STARTED.clear()
    CRASH_AT.clear()
    yield


def train_output(root: Path, steps=(100, 200, 300)) -> Path:
    """A training output folder layout with one folder per checkpoint step."""
    out = root / "train_out"
    for step in steps:
        folder = out / "checkpoints" / str(step)
        folder.mkdir(parents=True)
        (folder / "config.json").write_text("{}")
        (folder / "policy.safetensors").write_bytes(b"")
    return out


PARAMS = {"trials": 8, "rounds": [3, 3, 2], "time_limit_s": 20.0, "image_size": 32}


def run(root: Path, params=PARAMS) -> Path:
    inputs = {"policy": input_ref("train", "train0", train_output(root)
                                  if not (root / "train_out").exists() else root / "train_out")}
    return run_inline("eval_toy", params, root, task_id="e0", inputs=inputs)


def events(root: Path, table: str) -> list[dict]:
    lines = (root / "work" / "e0" / "events.jsonl").read_text().splitlines()
    rows = [json.loads(line) for line in lines]
    return [r for r in rows if r["type"] == "record" and r["table"] == table]


def test_eval_prunes_the_bad_checkpoint_and_reports_the_best(tmp_path: Path) -> None:
    artifact = run(tmp_path)
    results = json.loads((artifact / "results.json").read_text())
    assert results["best_checkpoint"] == 300  # tie on rate and trials → the later step
    assert results["success_rate"] == 1.0 and results["n_trials"] == 8 and results["se"] == 0.0
    per = results["per_checkpoint"]
    # 0/3 against 3/3: P(p > p_best) = 1/70 < 0.05, dropped after the first round
    assert per["100"]["n"] == 3 and per["100"]["successes"] == 0
    assert per["100"]["pruned_after_round"] == 0
    assert per["200"]["n"] == per["300"]["n"] == 8
    assert results["trials_run"] == 19 and results["trials_without_pruning"] == 24
    trials = events(tmp_path, "trials")
    assert len(trials) == 19
    first = trials[0]["data"]
    assert set(first) == {"checkpoint", "trial", "initial_condition", "success", "failure_reason",
                          "position_error_m", "angle_error_rad", "duration_s", "behaviour"}
    assert {t["data"]["failure_reason"] for t in trials if t["data"]["checkpoint"] == "100"} == {
        "timeout"}
    pruning = events(tmp_path, "pruning")
    assert [p["key"] for p in pruning] == ["round0", "round1"]
    assert pruning[0]["data"]["dropped"] == ["100"] and pruning[1]["data"]["dropped"] == []


def test_interrupted_eval_resumes_without_rerunning_trials(tmp_path: Path) -> None:
    CRASH_AT["300"] = 5
    with pytest.raises(RuntimeError, match="interrupted at trial 5"):
        run(tmp_path)
    first_run = list(STARTED)
    finished = [json.loads(line) for line in
                (tmp_path / "work" / "e0" / "trials.jsonl").read_text().splitlines()]
    assert ("300", 4) in {(r["checkpoint"], r["trial"]) for r in finished}
    CRASH_AT.clear()
    STARTED.clear()
    artifact = run(tmp_path)
    assert not set(STARTED) & {(r["checkpoint"], r["trial"]) for r in finished}
    assert ("300", 5) in STARTED
    assert len(first_run) + len(STARTED) == 19
    results = json.loads((artifact / "results.json").read_text())
    assert results["trials_run"] == 19 and results["best_checkpoint"] == 300


def test_latest_without_pruning_runs_every_trial_and_writes_videos(tmp_path: Path) -> None:
    params = {**PARAMS, "trials": 3, "checkpoints": "latest", "prune": "none",
              "video_trials": 1, "time_limit_s": 3.0}
    artifact = run(tmp_path, params)
    results = json.loads((artifact / "results.json").read_text())
    assert list(results["per_checkpoint"]) == ["300"] and results["n_trials"] == 3
    assert results["pruning"] == []
    videos = sorted((artifact / "videos" / "300").iterdir())
    assert [v.name for v in videos] == ["trial_0000.gif"]
    from PIL import Image

    with Image.open(videos[0]) as gif:
        assert gif.n_frames >= 10 and gif.size == (480, 160)


def test_params_are_checked() -> None:
    with pytest.raises(ValueError, match="rounds"):
        EvalParams(rounds=[])
    with pytest.raises(ValueError, match="trials"):
        EvalParams(trials=0)
    assert EvalTask().resources(EvalParams(n_envs=2)).cpus == 2


def test_eval_device_auto_loads_policies_on_a_machine_without_a_gpu(tmp_path) -> None:
    """``eval.device: auto`` (the pixel learning check's) means CUDA when there is one."""
    import torch

    from cotrainctl.tasks.eval import EvalTask
    from tests.evaluate.eval_checkpoints import write_tiny_train_output

    root = write_tiny_train_output(tmp_path / "train", steps=(10,))
    policy = EvalTask().load_policy(root / "checkpoints" / "10", "auto")
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert policy.device.type == expected
