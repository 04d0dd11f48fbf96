"""The ``alpha_search`` kind in process: real tiny trainings, evaluation in the kinematic world.

Each trial trains a real tiny policy. The evaluation is the shipped ``eval`` kind with its seams
pointed at the toy world: the checkpoint's own training α decides how many of the four trials
its scripted controller solves (round(4α)), so every objective has a known value.
"""

from __future__ import annotations

import json
import sqlite3
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluate"))

from eval_toy_env import HOME, ToyEnvFactory, push_to_goal_waypoints  # noqa: E402

from cotrainctl.evaluate.scripted import WaypointPolicy  # noqa: E402
from cotrainctl.runners.execute import input_ref, run_inline  # noqa: E402
from cotrainctl.tasks.alpha_search import (  # noqa: E402
    AlphaSearchParams,
    AlphaSearchTask,
    TrialOutcome,
    best_outcome,
)
from cotrainctl.tasks.eval import EvalParams, EvalTask  # noqa: E402
from cotrainctl.tasks.registry import get_kind, register  # noqa: E402
from cotrainctl.tasks.train import TrainTask  # noqa: E402
from cotrainctl.train.synthetic import write_synthetic_dataset  # noqa: E402

IMAGE = 40
ICS = [(0.45, -0.05, 0.0), (0.70, -0.12, 0.0), (0.55, -0.20, 0.0), (0.66, 0.02, 0.0)]
TRAIN = {
    "preset": "tiny",
    "steps": 2,
    "batch_size": 4,
    "lr": 1e-3,
    "warmup_steps": 1,
    "checkpoints": 1,
    "device": "cpu",
}
EVAL = {
    "trials": len(ICS),
    "prune": "none",
    "checkpoints": "latest",
    "time_limit_s": 20.0,
    "image_size": IMAGE,
}
PARAMS = {"trials": 2, "seed": 0, "train": TRAIN, "eval": EVAL}
#: (kind, trial folder) of every sub-task run started, across runs
STARTED: list[tuple[str, str]] = []
#: trial folders whose evaluation raises once, as if the task were killed there
CRASH_ONCE: set[str] = set()


def _trial_of(path: Path) -> str:
    return next(part for part in path.parts if part.startswith("trial-"))


class CountingTrainTask(TrainTask):
    """The real ``train`` kind, noting each run it starts."""

    name = "alpha_test_train"

    def run(self, params, ctx):
        STARTED.append(("train", _trial_of(ctx.workdir)))
        return super().run(params, ctx)


class ToyEvalTask(EvalTask):
    """The real ``eval`` kind on the toy world; the policy solves round(4α) of the trials."""

    name = "alpha_test_eval"

    def run(self, params, ctx):
        trial = _trial_of(ctx.workdir)
        STARTED.append(("eval", trial))
        if trial in CRASH_ONCE:
            CRASH_ONCE.discard(trial)
            raise RuntimeError(f"killed while evaluating {trial}")
        return super().run(params, ctx)

    def load_policy(self, checkpoint_dir: Path, device: str):
        checkpoint = json.loads((checkpoint_dir / "checkpoint.json").read_text())
        solved = round(len(ICS) * checkpoint["trainer"]["alpha"])
        waypoints = {
            i: push_to_goal_waypoints(ic[:2]) if i < solved else [] for i, ic in enumerate(ICS)
        }
        return WaypointPolicy(waypoints, start_xy=HOME, speed_m_s=0.15)

    def env_factory(self, params: EvalParams):
        return ToyEnvFactory(image_size=params.image_size, time_limit_s=params.time_limit_s)

    def initial_conditions(self, params: EvalParams):
        return ICS[: params.trials]


class ToyAlphaSearchTask(AlphaSearchTask):
    name = "alpha_search_toy"
    train_kind = "alpha_test_train"
    eval_kind = "alpha_test_eval"


@pytest.fixture(autouse=True)
def toy_kinds():
    for kind in (CountingTrainTask, ToyEvalTask, ToyAlphaSearchTask):
        register(kind)
    STARTED.clear()
    CRASH_ONCE.clear()
    yield


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("datasets")
    refs = {}
    for role, (episodes, seed, shift) in {
        "target": (2, 0, 0.0),
        "sim": (2, 1, 0.2),
        "test": (1, 2, 0.0),
    }.items():
        folder = root / role
        folder.mkdir()
        write_synthetic_dataset(
            folder / "episodes.zarr",
            episodes,
            image_size=IMAGE,
            seed=seed,
            domain_shift=shift,
            length=20,
        )
        refs[role] = input_ref("import", f"{role}-id", folder)
    return refs


@pytest.fixture(scope="module")
def finished(tmp_path_factory, inputs):
    """One uninterrupted two-trial search, and the sub-task runs it started."""
    register(CountingTrainTask)
    register(ToyEvalTask)
    register(ToyAlphaSearchTask)
    STARTED.clear()
    root = tmp_path_factory.mktemp("search")
    artifact = run_inline("alpha_search_toy", PARAMS, root, task_id="s0", inputs=inputs, cpus=2)
    return root, artifact, list(STARTED)


def _summary(artifact: Path) -> dict:
    return json.loads((artifact / "MANIFEST.json").read_text())["summary"]


def _study_trials(workdir: Path) -> list[tuple[int, str, float | None]]:
    with sqlite3.connect(workdir / "study.db") as db:
        return db.execute(
            "SELECT number, state, value FROM trials "
            "LEFT JOIN trial_values USING (trial_id) ORDER BY number"
        ).fetchall()


def _events(workdir: Path, kind: str) -> list[dict]:
    rows = [json.loads(line) for line in (workdir / "events.jsonl").read_text().splitlines()]
    return [row for row in rows if row["type"] == kind]


def test_search_trains_and_evaluates_each_proposed_alpha(finished) -> None:
    root, artifact, started = finished
    summary = _summary(artifact)
    assert set(summary) == {"trials", "best_alpha", "best_objective", "study_name"}
    trials = summary["trials"]
    assert len(trials) == 2 and all(set(t) == {"alpha", "objective", "n_trials"} for t in trials)
    for trial in trials:
        assert 0.0 <= trial["alpha"] <= 1.0 and trial["n_trials"] == len(ICS)
        assert trial["objective"] == pytest.approx(round(len(ICS) * trial["alpha"]) / len(ICS))
    assert trials[0]["alpha"] != trials[1]["alpha"]
    assert summary["best_objective"] == max(t["objective"] for t in trials)
    assert summary["best_alpha"] in [
        t["alpha"] for t in trials if t["objective"] == summary["best_objective"]
    ]
    assert summary["study_name"] == "alpha_search-s0"
    assert started == [
        ("train", "trial-1"),
        ("eval", "trial-1"),
        ("train", "trial-2"),
        ("eval", "trial-2"),
    ]
    workdir = root / "work" / "s0"
    assert [(n, state) for n, state, _ in _study_trials(workdir)] == [
        (0, "COMPLETE"),
        (1, "COMPLETE"),
    ]
    for trial in (1, 2):
        assert (workdir / f"trial-{trial}" / "train-out" / "MANIFEST.json").exists()
        assert (workdir / f"trial-{trial}" / "eval-out" / "results.json").exists()


def test_search_reports_records_metrics_and_the_best_policy(finished) -> None:
    root, artifact, _ = finished
    summary = _summary(artifact)
    workdir = root / "work" / "s0"
    records = _events(workdir, "record")
    assert [(r["table"], r["key"]) for r in records] == [
        ("alpha_search", "1"),
        ("alpha_search", "2"),
    ]
    assert [r["data"] for r in records] == summary["trials"]
    metrics = _events(workdir, "metric")
    assert [(m["name"], m["step"], m["value"]) for m in metrics] == [
        ("objective", i + 1, t["objective"]) for i, t in enumerate(summary["trials"])
    ]
    progress = json.loads((workdir / "progress.json").read_text())
    assert progress["done"] == progress["total"] == 2
    assert progress["info"] == {"alpha": summary["best_alpha"], "best": summary["best_objective"]}
    details = json.loads((artifact / "alpha_search.json").read_text())
    assert [t["alpha"] for t in details["trials"]] == [t["alpha"] for t in summary["trials"]]
    assert all(t["action_mse"] > 0 and t["best_checkpoint"] == 2 for t in details["trials"])
    best = details["best"]["number"]
    assert details["best"]["alpha"] == summary["best_alpha"]
    policy = artifact / "best_policy"
    assert sorted(p.name for p in (policy / "checkpoints").iterdir()) == ["2", "latest"]
    trained = workdir / f"trial-{best}" / "train-out"
    assert (policy / "checkpoints" / "latest" / "policy.safetensors").read_bytes() == (
        trained / "checkpoints" / "latest" / "policy.safetensors"
    ).read_bytes()
    assert (
        json.loads((policy / "eval_results.json").read_text())["success_rate"]
        == (summary["best_objective"])
    )
    manifest = json.loads((artifact / "MANIFEST.json").read_text())
    assert "best_policy/checkpoints/latest/policy.safetensors" in manifest["files"]


def test_running_the_finished_search_again_adds_no_trials(finished, inputs) -> None:
    root, artifact, _ = finished
    before = _summary(artifact)
    (artifact / "MANIFEST.json").rename(artifact / "MANIFEST.moved")  # as if never published
    try:
        again = run_inline("alpha_search_toy", PARAMS, root, task_id="s0", inputs=inputs)
        assert _summary(again) == before
        assert STARTED == []  # no training or evaluation redone
        assert len(_study_trials(root / "work" / "s0")) == 2
    finally:
        if (artifact / "MANIFEST.moved").exists():
            (artifact / "MANIFEST.moved").unlink()


def test_a_search_killed_in_trial_two_resumes_it_without_redoing_trial_one(
    tmp_path, inputs, finished
) -> None:
    CRASH_ONCE.add("trial-2")
    with pytest.raises(RuntimeError, match="killed while evaluating trial-2"):
        run_inline("alpha_search_toy", PARAMS, tmp_path, task_id="s0", inputs=inputs)
    workdir = tmp_path / "work" / "s0"
    assert [(n, state) for n, state, _ in _study_trials(workdir)] == [
        (0, "COMPLETE"),
        (1, "RUNNING"),
    ]
    STARTED.clear()
    artifact = run_inline("alpha_search_toy", PARAMS, tmp_path, task_id="s0", inputs=inputs)
    # trial 2's training was published before the kill: only its evaluation runs again
    assert STARTED == [("eval", "trial-2")]
    assert [(n, state) for n, state, _ in _study_trials(workdir)] == [
        (0, "COMPLETE"),
        (1, "COMPLETE"),
    ]
    # the sampler is re-seeded per proposal: the same α values as the uninterrupted search
    assert _summary(artifact) == _summary(finished[1])


def test_best_outcome_breaks_ties_by_action_mse_then_trial_order() -> None:
    outcomes = [
        TrialOutcome(1, 0.2, 0.5, 4, 0.03, 2),
        TrialOutcome(2, 0.6, 0.5, 4, 0.01, 2),
        TrialOutcome(3, 0.9, 0.25, 4, 0.001, 2),
        TrialOutcome(4, 0.4, 0.5, 4, 0.01, 2),
    ]
    assert best_outcome(outcomes).number == 2
    assert (
        best_outcome(
            [TrialOutcome(1, 0.2, 0.5, 4, None, 2), TrialOutcome(2, 0.3, 0.5, 4, 0.2, 2)]
        ).number
        == 2
    )
    with pytest.raises(ValueError, match="at least one finished trial"):
        best_outcome([])


def test_params_are_checked_against_the_train_and_eval_kinds() -> None:
    with pytest.raises(ValueError, match="train.alpha must not be set"):
        AlphaSearchParams(trials=2, train={**TRAIN, "alpha": 0.5}, eval=EVAL)
    with pytest.raises(ValueError, match="steps"):
        AlphaSearchParams(trials=2, train={**TRAIN, "steps": 0}, eval=EVAL)
    with pytest.raises(ValueError, match="rounds"):
        AlphaSearchParams(trials=2, train=TRAIN, eval={**EVAL, "rounds": []})
    with pytest.raises(ValueError, match="trials"):
        AlphaSearchParams(trials=0, train=TRAIN, eval=EVAL)
    with pytest.raises(ValueError, match="extra"):
        AlphaSearchParams(trials=2, train=TRAIN, eval=EVAL, sampler="random")
    kind = get_kind("alpha_search")
    assert isinstance(kind, AlphaSearchTask) and kind.Params is AlphaSearchParams
    resources = kind.resources(AlphaSearchParams(trials=3, train=TRAIN, eval=EVAL))
    assert resources.cpus == 2 and resources.gpus == 0 and resources.time_min >= 3 * 60


def test_missing_inputs_are_named(tmp_path, inputs) -> None:
    from cotrainctl.errors import TaskError

    with pytest.raises(TaskError, match="needs input.s. sim"):
        run_inline(
            "alpha_search_toy",
            PARAMS,
            tmp_path,
            task_id="bad",
            inputs={"target": inputs["target"], "test": inputs["test"]},
        )
