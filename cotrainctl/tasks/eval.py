"""The ``eval`` kind: roll out every checkpoint of a trained policy, prune, pick the best.

Input role ``policy``: a ``train`` or ``finetune`` output (``checkpoints/<step>/``). Every
checkpoint faces the same trials (the seeded evaluation set of the environment); with
``prune: bayesian`` the trials come in rounds and unlikely checkpoints are dropped between them.
Each finished trial is appended to ``trials.jsonl`` in the workdir and reported with
``ctx.record("trials", …)``, so an interrupted evaluation resumes at the first unfinished trial.

Outputs: ``results.json`` (per checkpoint n, successes, rate, se; the best checkpoint; the
pruning log), ``trials.jsonl`` (every trial) and ``videos/<checkpoint>/trial_<n>.gif``. The
``trials`` record of a video trial also holds ``track``: the success criteria's distances at
every video frame (slider position and angle error, pusher to home), which reports draw on the
video; it is not an output file, so the outputs stay those of version 1.

Every trial draws the policy's noise from its own generator, so the same trials come out for any
number of envs (``evaluate/vector.py``); with one env they are the trials the engine gave before
that change. Like the trainer's per-machine kernel choices, the fast sampler
(:class:`~cotrainctl.policy.model.FastSampler`) changes actions only by float rounding (about
1e-6), which is not a new version, though a closed-loop rollout can turn such a difference into
another outcome of a trial on the edge (docs/reproducing.md).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import Field

from cotrainctl.settings.evaluation import EvalSettings
from cotrainctl.tasks.base import (
    EVALUATION,
    Resources,
    TaskContext,
    TaskKind,
    TaskParams,
    TaskResult,
    WorkEstimate,
)

TRIAL_LOG = "trials.jsonl"
RESULTS_FILE = "results.json"
VIDEOS_DIR = "videos"


class EvalParams(TaskParams, EvalSettings):
    """Parameters of one evaluation: the evaluation settings and what the planner resolves."""

    #: side of the camera images the policy sees (its datasets' side)
    image_size: int = Field(96, ge=8, le=1024)
    #: render camera images (pixel policies); state policies roll out without rendering
    render: bool = True
    #: adaptive sweeps: this round ends after the first ``upto`` trials (None: all of them),
    #: continuing input ``previous`` (the round before) unless input ``gate`` stopped the α
    upto: int | None = Field(None, ge=1, le=1_000_000)


class EvalTask(TaskKind):
    """Evaluate the checkpoints of a policy in simulation."""

    name = "eval"
    version = 1
    produces = frozenset({EVALUATION})
    Params = EvalParams

    def resources(self, params: TaskParams) -> Resources:
        params = self.params_of(params, EvalParams)
        gpus = 1 if params.device.startswith("cuda") else 0
        return Resources(cpus=params.n_envs, gpus=gpus, memory_gb=2.0 + 1.0 * params.n_envs,
                         time_min=max(60, params.trials // 2))

    def estimate(self, params: TaskParams, inputs: Mapping[str, Mapping[str, Any]],
                 ) -> WorkEstimate:
        """Trials × checkpoints to roll out (an upper bound where pruning stops early; the
        fitted rate of past evaluations includes what their pruning saved). Priors per trial:
        1.1 s without rendering (50 state trials in 55 s on the 2-core development machine),
        30 s rendering on a CPU (the time limit's rule)."""
        params = self.params_of(params, EvalParams)
        checkpoints = 1 if params.checkpoints == "latest" else int(
            inputs.get("policy", {}).get("checkpoints", 4))
        # an adaptive round runs its own trials: from the previous round's end to ``upto``
        start = int(inputs.get("previous", {}).get("upto") or 0)
        return WorkEstimate(units=((params.upto or params.trials) - start) * checkpoints,
                            group=(params.render, params.n_envs, params.device),
                            prior_s=30.0 if params.render else 1.1)

    # -- overridable seams: where policies and environments come from --------------------------
    def load_policy(self, checkpoint_dir: Path, device: str) -> Any:
        """The policy of one checkpoint folder, on ``device`` (``auto``: CUDA when available)."""
        from cotrainctl.train.checkpoint import load_policy
        from cotrainctl.train.trainer import resolve_device

        return load_policy(checkpoint_dir, str(resolve_device(device)))

    def env_factory(self, params: EvalParams) -> Any:
        """A picklable builder of one evaluation environment."""
        from cotrainctl.evaluate.envs import SimEnvFactory

        return SimEnvFactory(params.env, dict(params.shifts), params.image_size,
                             params.time_limit_s, render=params.render)

    def initial_conditions(self, params: EvalParams) -> list[Any]:
        """The evaluation set: the same trials for every policy evaluated with these params."""
        from cotrainctl.evaluate.initial_conditions import evaluation_initial_conditions

        return evaluation_initial_conditions(params.env, params.seed, params.trials,
                                             shifts=params.shifts)

    def video_goal(self, params: EvalParams) -> tuple[tuple[float, float, float], str]:
        """The goal pose and slider shape drawn in trial videos."""
        from cotrainctl.evaluate.envs import SimEnvFactory

        scenario = SimEnvFactory(params.env, dict(params.shifts)).scenario()
        shape = scenario.task.object
        return tuple(scenario.goal), ("T" if shape == "mixed" else shape)

    def video_home(self, params: EvalParams) -> tuple[float, float]:
        """The pusher's home position, for the success-criteria track of video trials."""
        from cotrainctl.evaluate.envs import SimEnvFactory

        return tuple(SimEnvFactory(params.env, dict(params.shifts)).scenario().task.pusher_home)

    # -- the work --------------------------------------------------------------------------------
    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        params = self.params_of(params, EvalParams)
        from cotrainctl.evaluate.protocol import RolloutConfig
        from cotrainctl.evaluate.pruning import round_boundaries
        from cotrainctl.evaluate.rollout import TrialSpec
        from cotrainctl.evaluate.selection import (
            TrialLog,
            discover_checkpoints,
            evaluate_checkpoints,
        )
        from cotrainctl.tasks import gates

        policy_input = ctx.input("policy")
        passthrough = gates.eval_passthrough(ctx, float(policy_input.params.get("alpha", -1)))
        if passthrough is not None:
            return passthrough
        folders = discover_checkpoints(policy_input.path, params.checkpoints)
        specs = [TrialSpec(i, ic) for i, ic in enumerate(self.initial_conditions(params))]
        end = min(params.upto or params.trials, params.trials)
        boundaries = [b for b in (round_boundaries(params.trials, params.rounds)
                                  if params.prune == "bayesian" else [params.trials]) if b < end]
        boundaries.append(end)
        config = RolloutConfig(time_limit_s=params.time_limit_s, cfg_weight=params.cfg_weight,
                               seed=params.seed,
                               video_trials=frozenset(range(params.video_trials)))
        log = TrialLog(ctx.workdir / TRIAL_LOG)
        if "previous" in ctx.inputs:
            gates.continue_trials(ctx, log.path)
            gates.reemit_trials(ctx, log.path)
        done = log.load()
        total = end * len(folders)
        finished = sum(len(rows) for rows in done.values())
        goal, shape = self.video_goal(params) if params.video_trials else ((0.0, 0.0, 0.0), "T")
        home = self.video_home(params) if params.video_trials else (0.0, 0.0)

        def on_result(checkpoint: str, result: Any) -> None:
            nonlocal finished
            row = {"checkpoint": checkpoint, **result.to_json()}
            log.append(row)
            record = _trial_record(row)
            if result.frames:
                # the record (not an output file) keeps the criteria per video frame for reports
                record["track"] = _criteria_track(result, goal, home)
            ctx.record("trials", key=f"{checkpoint}:{result.trial}", data=record)
            if result.frames:
                _write_video(ctx.output_dir, checkpoint, result, goal, shape)
            finished += 1
            ctx.progress(finished, total, checkpoint=checkpoint, trial=result.trial)

        def on_prune(decision: Any) -> None:
            ctx.record("pruning", key=f"round{decision.round_index}", data=decision.to_json())

        policies = {name: _loader(self, folder, params.device) for name, folder in folders.items()}
        selection = evaluate_checkpoints(policies, self.env_factory(params), specs, config,
                                         boundaries=boundaries,
                                         bayesian=params.prune == "bayesian",
                                         n_envs=params.n_envs, done=done, on_result=on_result,
                                         on_prune=on_prune)
        summary = _summary(selection)
        results = {**summary, "boundaries": boundaries, "finalists": selection.finalists,
                   "pruning": [d.to_json() for d in selection.pruning],
                   "trials_run": sum(s["n"] for s in summary["per_checkpoint"].values()),
                   "trials_without_pruning": params.trials * len(folders)}
        (ctx.output_dir / RESULTS_FILE).write_text(json.dumps(results, indent=1))
        if log.path.exists():
            shutil.copyfile(log.path, ctx.output_dir / TRIAL_LOG)
        ctx.progress(total, total)
        _log_to_trackers(ctx, summary, policy_input.task_id)
        return TaskResult(summary)


def _log_to_trackers(ctx: TaskContext, summary: dict[str, Any], policy_id: str) -> None:
    """Success ± SE per checkpoint into the runs the policy's training opened with the trackers
    of ``$COTRAINCTL_TRACKERS`` (:func:`cotrainctl.train.trackers.log_evaluation`). The store
    holds the results whatever happens here: a tracker that fails is a warning, not a failed
    evaluation (``cotrainctl sync`` writes them later)."""
    import logging

    from cotrainctl.train.trackers import eval_videos, log_evaluation, trackers_from_env

    try:
        names = trackers_from_env()
        if names:
            log_evaluation(names, ctx.workdir.parent / policy_id, summary["per_checkpoint"],
                           videos=eval_videos(ctx.output_dir),
                           best_checkpoint=summary.get("best_checkpoint"))
    except Exception as error:  # noqa: BLE001 - the evaluation itself succeeded
        logging.getLogger(__name__).warning("task %s: evaluation not logged to the trackers: "
                                            "%s", ctx.task_id, error)


def _loader(kind: EvalTask, folder: Path, device: str) -> Any:
    return lambda: kind.load_policy(folder, device)


def _trial_record(row: dict[str, Any]) -> dict[str, Any]:
    keys = ("checkpoint", "trial", "initial_condition", "success", "failure_reason",
            "position_error_m", "angle_error_rad", "duration_s", "behaviour")
    return {key: row[key] for key in keys}


def _write_video(output_dir: Path, checkpoint: str, result: Any, goal: Any, shape: str) -> None:
    from cotrainctl.evaluate.video import write_trial_gif

    path = output_dir / VIDEOS_DIR / checkpoint / f"trial_{result.trial:04d}.gif"
    write_trial_gif(path, result.frames, goal, shape=shape, goal_overhead=result.goal_overhead)


def _criteria_track(result: Any, goal: Any, home: Any) -> dict[str, list[float]]:
    from cotrainctl.evaluate.video import criteria_track

    return criteria_track(result.frames, goal, home)


def _summary(selection: Any) -> dict[str, Any]:
    table = selection.per_checkpoint()
    best = selection.best
    return {"best_checkpoint": int(best) if best.isdigit() else best,
            "success_rate": table[best]["rate"], "n_trials": table[best]["n"],
            "se": table[best]["se"], "per_checkpoint": table}
