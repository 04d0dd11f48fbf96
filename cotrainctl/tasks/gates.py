"""Adaptive sweeps: the ``select`` and ``stop`` gate kinds and the rung glue of ``train``/``eval``.

The plan stays a static task graph; the decisions are the gates' *outputs* (docs/adaptive.md):

* ``select`` reads every α's rung output of one family (inputs ``a0``, ``a1``, …: ``train``
  tasks stopped at ``stop_at``) and writes ``decision.json``: the α promoted to the next rung
  (:func:`cotrainctl.analysis.adaptive.promote`). An α already pruned at an earlier rung (its
  output is a passthrough) takes no part.
* ``stop`` reads every α's evaluation round of one cell (inputs ``a0``, …: ``eval`` tasks with
  ``upto`` trials) and writes which α run the next round and which stopped, with their
  posterior probability of beating the cell's best
  (:func:`cotrainctl.analysis.adaptive.stop_round`) or, for rule ``sequential``, the
  e-values of the best against each other α and each stopped α's reason
  (:func:`cotrainctl.analysis.adaptive.stop_round_sequential`).

A ``train`` task with a ``gate`` input whose α was not promoted publishes its ``parent``'s
checkpoints with ``pruned: {at_step, reason}`` in ``policy.json`` (:func:`publish_passthrough`);
otherwise it continues the parent's resumable state (:func:`seed_from_parent`) and trains on
the full run's schedule to ``stop_at`` (:func:`train_rung`, :func:`publish_rung`). An ``eval``
task with a ``gate`` input whose α stopped passes the previous round's results through with
``stopped: {after_trials, p}`` (and the sequential rule's ``reason``); an eval of a pruned
policy passes ``pruned`` through and runs no trial. Gates are cheap and import no torch.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, model_validator

from cotrainctl.errors import TaskError
from cotrainctl.settings.sweep import PromotionSettings, StoppingSettings
from cotrainctl.tasks.base import (
    Resources,
    TaskContext,
    TaskKind,
    TaskParams,
    TaskResult,
    WorkEstimate,
)

DECISION_FILE = "decision.json"
#: a rung's resumable training state (weights, optimizer, sampler, RNG) for the next rung
RESUME_DIR = "resume"
#: every metric a rung and its ancestors recorded, re-recorded by the next rung
CURVES_FILE = "curves.jsonl"
POLICY_FILE = "policy.json"
RESULTS_FILE = "results.json"
TRIAL_LOG = "trials.jsonl"


# -- the gates ---------------------------------------------------------------------------
class SelectParams(TaskParams, PromotionSettings):
    """One rung's promotion rule (``sweep.adaptive``), after ``at_step`` steps."""

    rung: int = Field(ge=0, le=1_000_000)
    at_step: int = Field(gt=0, le=10_000_000)


class StopParams(TaskParams, StoppingSettings):
    """One evaluation round's stopping rule: ``bayesian`` (``threshold``) or ``sequential``
    (``error``, with ``cap``, the evaluation's trials)."""

    round: int = Field(ge=0, le=1_000_000)
    after_trials: int = Field(gt=0, le=1_000_000)
    #: the α of inputs ``a0``, ``a1``, … in order
    alphas: list[Annotated[float, Field(ge=0.0, le=1.0)]] = Field(min_length=1)
    cap: int | None = Field(None, gt=0, le=1_000_000)

    @model_validator(mode="after")
    def _cap(self) -> StopParams:
        if self.rule == "sequential" and (self.cap is None or self.cap < self.after_trials):
            raise ValueError(f"rule 'sequential' needs cap (the evaluation's trials) >= "
                             f"after_trials ({self.after_trials}), got {self.cap}")
        return self


class _GateTask(TaskKind):
    """What the gates share: one small slot, one unit of work, no batching group."""

    slot = Resources(cpus=1, memory_gb=0.5, time_min=5)

    def estimate(self, params: TaskParams, inputs: Mapping[str, Mapping[str, Any]],
                 ) -> WorkEstimate:
        return WorkEstimate(units=1, group=(), prior_s=1.0)


class SelectTask(_GateTask):
    """Promote the α of one family that go on training (successive halving)."""

    name = "select"
    version = 1
    Params = SelectParams

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        from cotrainctl.analysis.adaptive import Candidate, promote

        assert isinstance(params, SelectParams)
        candidates, already = [], []
        for role in sorted(ctx.inputs):
            artifact = ctx.input(role)
            summary = _read_json(artifact.path / POLICY_FILE, role)
            alpha = float(artifact.params["alpha"])
            if summary.get("pruned"):
                already.append(alpha)
                continue
            metrics = summary.get("metrics", {}).get(str(summary.get("latest")), {})
            if params.signal not in metrics:
                raise TaskError(f"input '{role}' (task {artifact.task_id}) recorded no "
                                f"{params.signal} at step {summary.get('latest')}")
            candidates.append(Candidate(alpha, float(metrics[params.signal]),
                                        float(metrics.get(f"{params.signal}_se", 0.0))))
        decision = promote(candidates, keep=params.keep, eta=params.eta, margin=params.margin)
        # an α pruned at an earlier rung stays pruned (its passthrough keeps the first reason)
        decision.pruned.update(dict.fromkeys(already, "pruned at an earlier rung"))
        out = {"rung": params.rung, "at_step": params.at_step, "signal": params.signal,
               "keep": params.keep, **decision.to_json(), "already_pruned": already,
               "candidates": [{"alpha": c.alpha, "value": c.value, "se": c.se}
                              for c in candidates]}
        (ctx.output_dir / DECISION_FILE).write_text(json.dumps(out, indent=1))
        return TaskResult({"rung": params.rung, "promoted": decision.promoted,
                           "pruned": sorted(decision.pruned)})


class StopTask(_GateTask):
    """Stop the evaluation of the α of a cell that cannot be its best (Bayesian or sequential
    stopping)."""

    name = "stop"
    version = 1
    Params = StopParams

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        from cotrainctl.analysis.adaptive import stop_round, stop_round_sequential
        from cotrainctl.evaluate.pruning import CheckpointStats

        assert isinstance(params, StopParams)
        counts: dict[float, CheckpointStats] = {}
        evaluated = 0  # α of the cell not pruned at a rung: the sequential rule's comparisons
        for role in sorted(ctx.inputs):
            artifact = ctx.input(role)
            results = _read_json(artifact.path / RESULTS_FILE, role)
            if results.get("pruned"):
                continue
            evaluated += 1
            if results.get("stopped"):
                continue
            alpha = float(params.alphas[int(role[1:])])
            best = results["per_checkpoint"][str(results["best_checkpoint"])]
            counts[alpha] = CheckpointStats(int(best["successes"]), int(best["n"]))
        if params.rule == "sequential":
            assert params.cap is not None  # StopParams requires it
            decision = stop_round_sequential(
                counts, after_trials=params.after_trials, cap=params.cap, error=params.error,
                n_alphas=evaluated, best_to_cap=params.best_to_cap)
            rule = {"error": params.error, "cap": params.cap}
        else:
            decision = stop_round(counts, after_trials=params.after_trials,
                                  threshold=params.threshold, best_to_cap=params.best_to_cap)
            rule = {"threshold": params.threshold}
        out = {"round": params.round, **rule, **decision.to_json()}
        (ctx.output_dir / DECISION_FILE).write_text(json.dumps(out, indent=1))
        return TaskResult({"round": params.round, "go_on": decision.go_on,
                           "decided": decision.decided})


# -- train: gate, parent, rung ------------------------------------------------------------
def gate_entry(ctx: TaskContext, alpha: float, key: str) -> dict[str, Any] | None:
    """The gate's entry for ``alpha`` under ``key`` (``pruned`` of a ``select`` decision,
    ``stopped`` of a ``stop`` decision), None when the task has no gate or the α goes on."""
    if "gate" not in ctx.inputs:
        return None
    decision = _read_json(ctx.input("gate").path / DECISION_FILE, "gate")
    for entry in decision.get(key, []):
        if float(entry["alpha"]) == alpha:
            return {**entry, "gate": decision}
    return None


def publish_passthrough(ctx: TaskContext, entry: dict[str, Any]) -> TaskResult:
    """A pruned α's rung: the parent's checkpoints and summary, with ``pruned``."""
    parent = ctx.input("parent").path
    summary = _read_json(parent / POLICY_FILE, "parent")
    gate = entry["gate"]
    pruned = summary.get("pruned") or {"at_step": int(summary["latest"]),
                                       "reason": f"rung {gate['rung']}: {entry['reason']}",
                                       "rung": int(gate["rung"])}
    shutil.copytree(parent / "checkpoints", ctx.output_dir / "checkpoints", dirs_exist_ok=True)
    _reemit_curves(ctx, parent)
    if (parent / CURVES_FILE).exists():
        shutil.copyfile(parent / CURVES_FILE, ctx.output_dir / CURVES_FILE)
    summary = {**summary, "pruned": pruned}
    summary.pop("rung", None)
    (ctx.output_dir / POLICY_FILE).write_text(json.dumps(summary, indent=1))
    last = summary.get("metrics", {}).get(str(summary["latest"]), {})
    return TaskResult({"checkpoints": summary["checkpoints"], "pruned": pruned,
                       **{k: float(v) for k, v in last.items()}})


def seed_from_parent(ctx: TaskContext) -> None:
    """Put the parent rung's resumable state into this workdir (once), so the trainer resumes
    where the parent stopped; its published checkpoints join as past milestones."""
    if "parent" not in ctx.inputs:
        return
    from cotrainctl.train.checkpoint import latest_checkpoint, write_latest_pointer

    root = ctx.workdir / "checkpoints"
    if latest_checkpoint(root) is not None:
        return  # an earlier attempt of this task already trained past the parent
    parent = ctx.input("parent").path
    summary = _read_json(parent / POLICY_FILE, "parent")
    rung = summary.get("rung")
    if not rung or not (parent / RESUME_DIR).is_dir():
        raise TaskError(f"input 'parent' (task {ctx.input('parent').task_id}) is not a "
                        "training rung: it has no resumable state")
    root.mkdir(parents=True, exist_ok=True)
    for step in summary["checkpoints"]:
        if int(step) != int(rung["stop_at"]):
            _copy_folder(parent / "checkpoints" / str(step), root / str(step))
    _copy_folder(parent / RESUME_DIR, root / str(rung["stop_at"]))
    _reemit_curves(ctx, parent)
    write_latest_pointer(root, str(rung["stop_at"]))


def train_rung(trainer: Any, stop_at: int) -> Any:
    """Run ``trainer`` (the full run's schedule) up to ``stop_at`` steps and leave its
    resumable state there (``Trainer.run(until=...)``: everything of step ``stop_at`` is done,
    logging and a milestone included), so a later rung continues exactly as the uninterrupted
    run would (``tests/adaptive/test_rungs.py`` checks the weights bit for bit)."""
    from cotrainctl.train.checkpoint import latest_checkpoint
    from cotrainctl.train.trainer import TrainResult

    trainer.run(until=stop_at)
    milestones = [s for s in trainer.config.checkpoint_steps() if s <= stop_at]
    latest = latest_checkpoint(trainer.root)
    if latest is None or int(latest.name) != stop_at:
        trainer.save(milestone=False)
    metrics = dict(trainer.metrics)
    if stop_at not in metrics:
        # the rung's signal: measured after the state is saved, so the next rung starts from
        # the random state of an uninterrupted run
        metrics[stop_at] = trainer.evaluate()
        for name, value in metrics[stop_at].items():
            if trainer.on_metric is not None:
                trainer.on_metric(name, value, stop_at)
    loss = float(getattr(trainer, "_shown_loss", float("nan")))
    return TrainResult(trainer.root, sorted({*milestones, stop_at}), metrics, loss)


def publish_rung(ctx: TaskContext, result: TaskResult, trainer: Any, stop_at: int,
                 ) -> TaskResult:
    """Add the rung's resumable state, its curves and ``rung`` to what ``_publish`` wrote."""
    _copy_folder(trainer.root / str(stop_at), ctx.output_dir / RESUME_DIR)
    path = ctx.output_dir / POLICY_FILE
    summary = json.loads(path.read_text())
    summary["rung"] = {"stop_at": stop_at, "steps": trainer.config.steps}
    path.write_text(json.dumps(summary, indent=1))
    write_curves(ctx)
    return TaskResult({**result.summary, "stop_at": stop_at})


def write_curves(ctx: TaskContext) -> None:
    """Every metric this task recorded (its parents' included), last value per (name, step)."""
    from cotrainctl.tasks.base import EVENTS_FILE

    found: dict[tuple[str, int], float] = {}
    events = ctx.workdir / EVENTS_FILE
    if events.exists():
        for line in events.read_text().splitlines():
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                continue
            if event.get("type") == "metric":
                found[(event["name"], int(event["step"]))] = float(event["value"])
    lines = [json.dumps({"name": n, "step": s, "value": v}) for (n, s), v in sorted(found.items())]
    (ctx.output_dir / CURVES_FILE).write_text("".join(f"{line}\n" for line in lines))


def _reemit_curves(ctx: TaskContext, parent: Path) -> None:
    path = parent / CURVES_FILE
    if not path.exists():
        return
    for line in path.read_text().splitlines():
        row = json.loads(line)
        ctx.metric(row["name"], row["value"], step=row["step"])


# -- eval: rounds ---------------------------------------------------------------------------
def eval_passthrough(ctx: TaskContext, alpha: float) -> TaskResult | None:
    """The output of an evaluation that runs no trial, or None when it must run: a pruned
    policy (``pruned`` passed on), a previous round already stopped or pruned, or an α this
    round's gate stopped (``stopped: {after_trials, p}``)."""
    policy_file = ctx.input("policy").path / POLICY_FILE
    policy = _read_json(policy_file, "policy") if policy_file.exists() else {}
    if policy.get("pruned"):
        results = {"pruned": policy["pruned"], "trials_run": 0, "per_checkpoint": {}}
        (ctx.output_dir / RESULTS_FILE).write_text(json.dumps(results, indent=1))
        return TaskResult({"pruned": policy["pruned"], "trials_run": 0})
    previous = ctx.inputs.get("previous")
    entry = gate_entry(ctx, alpha, "stopped")
    before = _read_json(previous.path / RESULTS_FILE, "previous") if previous else None
    if before is None or not (before.get("stopped") or entry is not None):
        return None
    stopped = before.get("stopped") or {"after_trials": int(entry["gate"]["after_trials"]),
                                        "p": float(entry["p"]),
                                        "round": int(entry["gate"]["round"]),
                                        **({"reason": str(entry["reason"])}
                                           if "reason" in entry else {})}
    results = {**before, "stopped": stopped}
    (ctx.output_dir / RESULTS_FILE).write_text(json.dumps(results, indent=1))
    if (previous.path / TRIAL_LOG).exists():
        shutil.copyfile(previous.path / TRIAL_LOG, ctx.output_dir / TRIAL_LOG)
        reemit_trials(ctx, previous.path / TRIAL_LOG)
    summary = {k: results[k] for k in ("best_checkpoint", "success_rate", "n_trials", "se",
                                       "per_checkpoint") if k in results}
    return TaskResult({**summary, "stopped": stopped})


def continue_trials(ctx: TaskContext, log_path: Path) -> None:
    """Start this round's trial log from the previous round's trials (once)."""
    previous = ctx.inputs.get("previous")
    if previous is None or log_path.exists():
        return
    source = previous.path / TRIAL_LOG
    if source.exists():
        staging = log_path.with_suffix(".tmp")
        shutil.copyfile(source, staging)
        staging.replace(log_path)


def reemit_trials(ctx: TaskContext, log_path: Path) -> None:
    """Record every trial of a log under this task (records are upserted by key)."""
    keys = ("checkpoint", "trial", "initial_condition", "success", "failure_reason",
            "position_error_m", "angle_error_rad", "duration_s", "behaviour")
    for line in log_path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        ctx.record("trials", key=f"{row['checkpoint']}:{row['trial']}",
                   data={k: row.get(k) for k in keys})


def _copy_folder(source: Path, destination: Path) -> None:
    staging = destination.with_name(f".{destination.name}.tmp")
    if staging.exists():
        shutil.rmtree(staging)
    shutil.copytree(source, staging)
    if destination.exists():
        shutil.rmtree(destination)
    staging.rename(destination)


def _read_json(path: Path, role: str) -> dict[str, Any]:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        raise TaskError(f"input '{role}': cannot read {Path(path).name} in {Path(path).parent}"
                        ) from None
