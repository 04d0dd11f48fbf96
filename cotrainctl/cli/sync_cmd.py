"""``cotrainctl sync SWEEP --to tensorboard|mlflow|wandb``: a finished sweep into a tracker.

One tracker run per policy (every ``train`` and ``finetune`` task of the sweep's cells), written
from what the store recorded: the training loss curve and the offline metrics per checkpoint,
the evaluation's success rate ± SE per checkpoint (the report's sqrt(p(1-p)/n)), the cell's
parameters as config and tags, and the rollout videos the evaluations recorded. Runs are
grouped by sweep (a TensorBoard folder, an MLflow experiment, a W&B group) and keyed by the
policy's task id, so that syncing again replaces or completes a run instead of doubling it.
"""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path
from typing import Annotated, Any

import typer

from cotrainctl.cli.common import err
from cotrainctl.cli.run import StoreOpt
from cotrainctl.errors import UsageError

#: the store's metric names → tracker tags (the trainer's own tags for live runs)
TRAIN_LOSS = "train_loss"
#: the cell coordinates that become tags (and config) of a run
TAG_KEYS = ("alpha", "alpha_label", "target_demos", "sim_demos", "seed", "strategy",
            "finetune_variant", "loss_weight", "cfg_weight")


def _tag(name: str) -> str:
    return "train/loss" if name == TRAIN_LOSS else f"eval/{name}"


def _short(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def run_name(kind: str, task_id: str, coords: dict[str, Any]) -> str:
    """The run's name, as a live training names its run (``tasks/train.py``)."""
    shown = {"alpha": "a", "target_demos": "DT", "sim_demos": "DS", "seed": "seed"}
    parts = [f"{kind}-{task_id[:12]}",
             *(f"{short}={_short(coords[key])}" for key, short in shown.items()
               if coords.get(key) is not None)]
    if kind == "train":
        parts.append(str(coords.get("strategy") or ""))
    return " ".join(parts).strip()


def sweep_records(session: Any, sweep_name: str, artifacts: Path | None) -> list[Any]:
    """One :class:`~cotrainctl.train.trackers.RunRecord` per policy of the sweep, in cell order.

    Raises:
        UsageError: no sweep of that name (the message lists the sweeps).
    """
    from cotrainctl.store.queries import find_sweep, kinds_of
    from cotrainctl.store.results import load_sweep_results, metric_values, sweep_policy_tasks
    from cotrainctl.tasks.base import POLICY
    from cotrainctl.tasks.registry import kinds_producing
    from cotrainctl.train.trackers import (
        RunRecord,
        eval_videos,
        success_scalars,
        wandb_run_id,
    )

    sweep = find_sweep(session, sweep_name)
    policies = sweep_policy_tasks(session, sweep.id, kinds_producing(POLICY))
    metrics = metric_values(session, [task.id for task, _ in policies])
    evaluated: dict[str, list[Any]] = defaultdict(list)
    for policy in load_sweep_results(session, sweep.name, artifacts=artifacts).policies:
        evaluated[policy.policy_id].append(policy)
    eval_kinds = {task_id: kind for kind, task_id in kinds_of(
        session, [p.eval_id for ps in evaluated.values() for p in ps])}
    records = []
    for task, cell in policies:
        task_id = task.id
        params = dict(task.params or {})
        # the run's coordinates: its cell's, with the policy's own seed (a finetune trains on
        # the target data alone, α = 1)
        coords = {**{key: getattr(cell, key) for key in TAG_KEYS},
                  "seed": params.get("seed", cell.seed),
                  **({"alpha": 1.0} if task.kind == "finetune" else {})}
        scalars: dict[int, dict[str, float]] = {
            step: {_tag(name): value for name, value in values.items()}
            for step, values in metrics.get(task_id, {}).items()}
        videos = []
        summary: dict[str, Any] = {"state": str(task.state)}
        last_step = max(scalars, default=None)
        for policy in evaluated.get(task_id, []):
            prefix = "real" if policy.real else "eval"
            for step, values in success_scalars(policy.per_checkpoint, prefix).items():
                scalars.setdefault(step, {}).update(values)
            summary[f"{prefix}/best_checkpoint"] = policy.best_checkpoint
            if policy.n_trials:
                summary[f"{prefix}/success_rate"] = policy.success_rate
                summary[f"{prefix}/success_se"] = policy.se
                summary[f"{prefix}/trials"] = policy.n_trials
            if not policy.real and artifacts is not None:
                folder = artifacts / eval_kinds.get(policy.eval_id, "eval") / policy.eval_id
                videos += eval_videos(folder, last_step)
        shown = {k: coords.get(k) for k in TAG_KEYS if coords.get(k) is not None}
        tags = {"kind": task.kind, "task_id": task_id, "sweep": sweep.name,
                **{k: str(v) for k, v in shown.items()}}
        config = {**params, **shown, "task_id": task_id, "kind": task.kind,
                  "sweep": sweep.name,
                  **({"eval_ids": ",".join(p.eval_id for p in evaluated[task_id])}
                     if evaluated.get(task_id) else {})}
        records.append(RunRecord(
            sweep=sweep.name, key=wandb_run_id(sweep.name, task_id),
            name=run_name(task.kind, task_id, coords), kind=task.kind, config=config,
            tags=tags, scalars=scalars, videos=videos, summary=summary))
    return records


def _check_backend(to: str) -> str:
    from cotrainctl.train.trackers import BACKENDS, missing_packages

    name = to.strip().lower()
    if name not in BACKENDS:
        raise UsageError(f"--to: unknown tracker '{to}'; known: {', '.join(sorted(BACKENDS))}")
    problems = missing_packages([name])
    if problems:
        raise UsageError(f"--to: {problems[0]}")
    return name


def sync(sweep: Annotated[str, typer.Argument(help="Sweep name.", show_default=False)],
         to: Annotated[str, typer.Option(
             "--to", metavar="TRACKER", show_default=False,
             help="tensorboard, mlflow or wandb.")],
         out: Annotated[Path | None, typer.Option(
             "--out", metavar="DIR", show_default=False,
             help="Where the runs go (default: <store>/trackers/<tracker>; for mlflow "
                  "$MLFLOW_TRACKING_URI when set, else DIR/mlflow.db).")] = None,
         store: StoreOpt = None) -> None:
    """Write a sweep that already ran into an experiment tracker, one run per policy.

    Each run holds the training loss curve, the offline metrics and the evaluation's success
    rate ± SE at every checkpoint, the cell's parameters as config and tags, and the recorded
    rollout videos (W&B videos, MLflow artifacts; TensorBoard lists their files). Runs are
    grouped by sweep and keyed by the policy's task id: syncing again replaces or completes
    them, it never doubles a point. Nothing leaves the machine unless MLFLOW_TRACKING_URI or
    WANDB_MODE say so. Exit code 2: an unknown sweep or tracker, or a tracker package that is
    not installed.
    """
    from cotrainctl.store.db import Store
    from cotrainctl.train.trackers import write_run

    backend = _check_backend(to)
    db = Store.open(store, create=False)
    with db.session(readonly=True) as session:
        records = sweep_records(session, sweep, db.layout.artifacts)
    tracking_uri = None
    if out is None:
        if backend == "mlflow" and os.environ.get("MLFLOW_TRACKING_URI"):
            tracking_uri = os.environ["MLFLOW_TRACKING_URI"]
        else:
            db.require_writable(f"sync --to {backend} (without --out DIR)")
        out = db.layout.root / "trackers" / backend
    if not records:
        err.print(f"sweep '{sweep}' has no trained policies: nothing to sync")
        return
    for record in records:
        write_run(backend, record, out, tracking_uri=tracking_uri)
    videos = sum(len(r.videos) for r in records)
    where = tracking_uri or str(out)
    err.print(f"synced {len(records)} runs of sweep '{sweep}' ({videos} videos) to {backend}: "
              f"{where}", markup=False, highlight=False)
    hints = {"tensorboard": f"tensorboard --logdir {out}",
             "mlflow": f"mlflow ui --backend-store-uri {tracking_uri or 'sqlite:///' + str((out / 'mlflow.db').resolve())}",
             "wandb": f"wandb sync {out}/wandb/offline-run-*"}
    if not (backend == "wandb" and os.environ.get("WANDB_MODE", "offline") != "offline"):
        err.print(f"view: {hints[backend]}", markup=False, highlight=False)


def register(app: typer.Typer) -> None:
    app.command()(sync)
