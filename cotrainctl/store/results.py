"""From the store to the analyses' input: one :class:`SweepResults` per sweep, read-only.

A cell's policies are its roles that have an evaluation role
(:func:`cotrainctl.roles.evaluation_role`): its ``train`` task (evaluated by ``eval``), with
finetuning its ``finetune`` task (evaluated by ``eval_finetune``), and any extra task of a kind
that produces policies whose evaluation the recipe plans as ``eval_<its role>``. Real-world trials recorded with ``cotrainctl record`` for
any of those policies are added as policies marked real.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from cotrainctl.analysis.results import (
    AlphaSearchResult,
    AlphaSearchTrial,
    KnnResult,
    PolicyResult,
    ProbeResult,
    RolloutVideo,
    SweepResults,
)
from cotrainctl.analysis.task_outputs import CURVE_METRICS, policy_result_from_eval
from cotrainctl.roles import FINETUNE_ROLE, TRAIN_ROLE, evaluation_role
from cotrainctl.settings.coords import CellCoords
from cotrainctl.store.models import (
    CellModel,
    CellTaskModel,
    EdgeModel,
    MetricModel,
    SettingModel,
    TaskModel,
    TaskState,
    TrialModel,
)
from cotrainctl.store.queries import chunks, find_sweep

REAL_EVAL_KIND = "real_eval"
#: the training loss a trainer records every ``log_every`` steps (not per checkpoint)
TRAIN_LOSS = "train_loss"
#: where an eval task writes the video of a recorded trial, under its artifact folder
VIDEO_PATH = "videos/{checkpoint}/trial_{trial:04d}.gif"


def cell_policies(roles: Collection[str]) -> list[tuple[str, str]]:
    """(policy role, evaluation role) of each policy of a cell that has its evaluation
    (``roles``: the cell's roles), the cell's ``train`` policy first."""
    pairs = [(role, evaluation_role(role)) for role in roles if evaluation_role(role) in roles]
    return sorted(pairs, key=lambda pair: (pair[0] != TRAIN_ROLE, pair[0]))


def policy_roles(kinds: Mapping[str, str], policy_kinds: Collection[str]) -> list[str]:
    """The roles of a cell's policies, those without an evaluation too (``kinds``: the cell's
    role → task kind; ``policy_kinds``: the kinds that produce policies): a role that has its
    evaluation role (:func:`cell_policies`), or a role of a policy kind named after its kind
    (``train``, ``finetune``, an extra task without ``as``, in a recipe without evaluations);
    ``train`` first. An α search's trial policies (``trial3_train``) are neither."""
    found = [role for role, kind in kinds.items()
             if evaluation_role(role) in kinds or (kind in policy_kinds and role == kind)]
    return sorted(found, key=lambda role: (role != TRAIN_ROLE, role))


def _trials_by_checkpoint(session: Session, task_ids: list[str]) -> dict[str, dict[str, list]]:
    result: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for part in chunks(task_ids):
        for trial in session.scalars(select(TrialModel).where(TrialModel.task_id.in_(part))
                                     .order_by(TrialModel.trial)):
            result[trial.task_id][trial.checkpoint].append(trial)
    return result


def _metric_curves(session: Session, task_ids: list[str]) -> dict[str, dict[str, dict[int, float]]]:
    curves: dict[str, dict[str, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    for part in chunks(task_ids):
        for task_id, name, step, value in session.execute(
                select(MetricModel.task_id, MetricModel.name, MetricModel.step, MetricModel.value)
                .where(MetricModel.task_id.in_(part),
                       MetricModel.name.in_((*CURVE_METRICS, TRAIN_LOSS)))):
            curves[task_id][name][step] = value
    return curves


def _best_checkpoint(summary: dict[str, Any] | None, trials: dict[str, list]) -> str | None:
    if summary and summary.get("best_checkpoint") is not None:
        return str(summary["best_checkpoint"])
    if not trials:
        return None
    return max(trials, key=lambda c: (sum(t.success for t in trials[c]) / len(trials[c]),
                                      len(trials[c])))


def _policy_result(policy_id: str, eval_id: str, coords: CellCoords,
                   summary: dict[str, Any] | None, trials: dict[str, list],
                   curves: dict[str, dict[int, float]], *, real: bool = False,
                   training: dict[str, Any] | None = None, finetune: str | None = None,
                   video_dir: Path | None = None) -> PolicyResult:
    """The eval's trials as the analyses' record; a ``latest`` checkpoint gets its step.

    With ``video_dir`` (the eval's artifact folder) the best checkpoint's recorded trials whose
    video file is there are attached as :attr:`PolicyResult.videos`.
    """
    curves = dict(curves)
    train_loss = curves.pop(TRAIN_LOSS, {})
    checkpoint = _best_checkpoint(summary, trials) or "none"
    last_step = max((s for c in curves.values() for s in c), default=None)

    def name(c: str) -> str:
        return str(last_step) if c == "latest" and last_step is not None else c

    per_checkpoint = {name(c): {"n": len(ts), "successes": sum(t.success for t in ts)}
                      for c, ts in trials.items()}
    per_checkpoint.setdefault(name(checkpoint), {"n": 0, "successes": 0})
    records = [{"checkpoint": name(c), "success": t.success,
                "failure_reason": t.failure_reason,
                "behaviour": (t.data or {}).get("behaviour")}
               for c, ts in trials.items() for t in ts]
    result = policy_result_from_eval(
        policy_id, eval_id, coords,
        {"best_checkpoint": name(checkpoint), "per_checkpoint": per_checkpoint},
        records, curves, real=real, training=training, finetune=finetune,
        variant=_variant(coords.sim_shifts))
    result.train_loss_curve = dict(train_loss)
    result.per_checkpoint = {c: dict(v) for c, v in per_checkpoint.items() if v["n"]}
    if video_dir is not None:
        result.videos = _videos(video_dir, checkpoint, trials.get(checkpoint, []))
    return result


def _videos(folder: Path, checkpoint: str, trials: list) -> list[RolloutVideo]:
    """The trials of one checkpoint whose video the eval wrote into ``folder``."""
    found = []
    for trial in trials:
        path = folder / VIDEO_PATH.format(checkpoint=checkpoint, trial=trial.trial)
        if not path.is_file():
            continue
        track = (trial.data or {}).get("track") or {}
        found.append(RolloutVideo(
            checkpoint=checkpoint, trial=trial.trial, success=bool(trial.success),
            path=str(path), failure_reason=trial.failure_reason,
            position_error_m=trial.position_error_m, angle_error_rad=trial.angle_error_rad,
            track={str(k): [float(x) for x in v] for k, v in track.items()}))
    return found


def artifacts_root(session: Session) -> Path | None:
    """The store's artifacts folder: the folder a URL store recorded in its settings, else that
    of a SQLite database file; None when neither is known (pass it to
    :func:`load_sweep_results`)."""
    from cotrainctl.store.db import ARTIFACTS_SETTING, StoreLayout

    recorded = session.scalar(select(SettingModel.value)
                              .where(SettingModel.key == ARTIFACTS_SETTING))
    if isinstance(recorded, str) and recorded:
        return StoreLayout(Path(recorded)).artifacts
    url = session.get_bind().engine.url
    if url.get_backend_name() != "sqlite" or url.database in (None, "", ":memory:"):
        return None
    return StoreLayout(Path(url.database).parent).artifacts


def load_sweep_results(session: Session, name: str, *,
                       artifacts: Path | None = None) -> SweepResults:
    """Everything the report needs about one sweep; says what is missing.

    Args:
        session: A session of the store.
        name: The sweep's name.
        artifacts: The store's artifacts folder, where the eval tasks' videos are; None finds
            it next to a SQLite database (no videos for other databases).
    """
    sweep = find_sweep(session, name)
    root = artifacts if artifacts is not None else artifacts_root(session)
    cells = {c.id: c for c in session.scalars(select(CellModel).where(
        CellModel.sweep_id == sweep.id).order_by(CellModel.index))}
    roles: dict[int, dict[str, str]] = defaultdict(dict)
    for part in chunks(list(cells)):
        for cell_id, role, task_id in session.execute(
                select(CellTaskModel.cell_id, CellTaskModel.role, CellTaskModel.task_id)
                .where(CellTaskModel.cell_id.in_(part))):
            roles[cell_id][role] = task_id
    task_ids = sorted({t for r in roles.values() for t in r.values()})
    tasks: dict[str, TaskModel] = {}
    for part in chunks(task_ids):
        tasks.update({t.id: t for t in session.scalars(select(TaskModel)
                                                        .where(TaskModel.id.in_(part)))})
    pairs = {cell_id: cell_policies(cell_roles) for cell_id, cell_roles in roles.items()}
    policy_ids = sorted({roles[c][p] for c, ps in pairs.items() for p, _ in ps})
    real_evals = _real_evals(session, policy_ids)
    eval_ids = sorted({roles[c][e] for c, ps in pairs.items() for _, e in ps}
                      | {e for ids in real_evals.values() for e in ids})
    trials = _trials_by_checkpoint(session, eval_ids)
    curves = _metric_curves(session, policy_ids)
    real_summaries = {t.id: t.summary for t in session.scalars(
        select(TaskModel).where(TaskModel.id.in_([e for ids in real_evals.values()
                                                   for e in ids])))}
    results = SweepResults(name=sweep.name, recipe={"text": sweep.recipe_text,
                                                    "path": sweep.recipe_path,
                                                    "overrides": list(sweep.overrides or [])},
                            # the rollouts sample their behaviour curves at the protocol's rate
                            behaviour_hz=BEHAVIOUR_HZ, tags=list(sweep.tags or []),
                            note=sweep.note or "")
    unfinished: Counter[str] = Counter()
    for cell_id, cell in cells.items():
        cell_roles = roles[cell_id]
        # a cell without coordinates trains and evaluates no policy
        coords = CellCoords.from_json(cell.coords) if cell.coords else None
        for policy_role, eval_role in pairs.get(cell_id, []) if coords is not None else []:
            assert coords is not None
            finetune = coords.finetune_variant if policy_role == FINETUNE_ROLE else None
            policy_id, eval_id = cell_roles[policy_role], cell_roles[eval_role]
            eval_task = tasks[eval_id]
            policy_task = tasks.get(policy_id)
            training = policy_task.summary if policy_task is not None else None
            train_params = dict(policy_task.params or {}) if policy_task is not None else {}
            if (eval_task.summary or {}).get("pruned"):
                continue  # an α an adaptive sweep stopped training: never evaluated
            if eval_task.state != TaskState.SUCCEEDED and not trials.get(eval_id):
                unfinished[eval_task.state] += 1
            else:
                video_dir = (root / eval_task.kind / eval_id) if root is not None else None
                policy = _policy_result(
                    policy_id, eval_id, coords, eval_task.summary, trials.get(eval_id, {}),
                    curves.get(policy_id, {}), training=training, finetune=finetune,
                    video_dir=video_dir)
                policy.train_params = train_params
                policy.eval_params = dict(eval_task.params or {})
                results.policies.append(policy)
            for real_id in real_evals.get(policy_id, []):
                policy = _policy_result(
                    policy_id, real_id, coords, real_summaries.get(real_id),
                    trials.get(real_id, {}), curves.get(policy_id, {}), real=True,
                    training=training, finetune=finetune)
                policy.train_params = train_params
                results.policies.append(policy)
        _analysis_results(results, cell_roles, tasks)
        if coords is not None:
            _alpha_search_result(results, coords,
                                 tasks.get(cell_roles.get("alpha_search", "")))
    results.compute = task_compute(session, sweep.id)
    if unfinished:
        results.missing.append("evaluations not finished: " + ", ".join(
            f"{n} {state}" for state, n in sorted(unfinished.items())))
    return results


def task_compute(session: Session, sweep_id: int) -> list[dict[str, Any]]:
    """Every task of a sweep with the seconds its attempts ran (the Compute section's input,
    :func:`cotrainctl.analysis.adaptive.compute_summary`)."""
    from sqlalchemy import func

    from cotrainctl.store.models import AttemptModel
    from cotrainctl.store.queries import sweep_task_ids

    rows = []
    for part in chunks(sweep_task_ids(session, sweep_id)):
        seconds = dict(session.execute(
            select(AttemptModel.task_id,
                   func.sum(AttemptModel.ended_at - AttemptModel.started_at))
            .where(AttemptModel.task_id.in_(part), AttemptModel.ended_at.is_not(None))
            .group_by(AttemptModel.task_id)).all())
        for task in session.scalars(select(TaskModel).where(TaskModel.id.in_(part))):
            rows.append({"id": task.id, "kind": task.kind, "state": task.state,
                         "label": task.label, "params": dict(task.params or {}),
                         "summary": dict(task.summary or {}),
                         "seconds": float(seconds.get(task.id) or 0.0)})
    return rows


def _alpha_search_result(results: SweepResults, coords: CellCoords,
                         task: TaskModel | None) -> None:
    """An α search's trials, when the cell ran one and it finished."""
    if task is None or task.state != TaskState.SUCCEEDED or not task.summary:
        return
    results.alpha_searches.append(AlphaSearchResult(
        target_demos=coords.target_demos, sim_demos=coords.sim_demos,
        trials=[AlphaSearchTrial(alpha=t["alpha"], objective=t["objective"],
                                 n_trials=t.get("n_trials")) for t in task.summary["trials"]],
        study_name=task.summary.get("study_name", task.id[:12])))


def _variant(sim_shifts: Mapping[str, Any]) -> str | None:
    """The paper's gap-removal variants, named as the report names them."""
    if sim_shifts.get("visual") == "target":
        return "no_visual_gap"
    if sim_shifts.get("physics") == "target":
        return "no_physics_gap"
    return None


def _real_evals(session: Session, policy_ids: list[str]) -> dict[str, list[str]]:
    found: dict[str, list[str]] = defaultdict(list)
    for part in chunks(policy_ids):
        for task_id, policy_id in session.execute(
                select(EdgeModel.task_id, EdgeModel.input_id)
                .join(TaskModel, TaskModel.id == EdgeModel.task_id)
                .where(EdgeModel.input_id.in_(part), TaskModel.kind == REAL_EVAL_KIND)):
            found[policy_id].append(task_id)
    return found


def _analysis_results(results: SweepResults, roles: dict[str, str],
                      tasks: dict[str, TaskModel]) -> None:
    """Probe and kNN task summaries, when the recipe asked for them and they finished."""
    probe = tasks.get(roles.get("probe", ""))
    if probe is not None and probe.state == TaskState.SUCCEEDED and probe.summary:
        for row in probe.summary.get("probes", []):
            if not any(p.policy_id == roles["train"] and p.location == row["location"]
                       for p in results.probes):
                results.probes.append(ProbeResult(policy_id=roles["train"],
                                                  location=row["location"],
                                                  accuracy=row["accuracy"],
                                                  n_train=row["n_train"], n_test=row["n_test"]))
    knn = tasks.get(roles.get("knn", ""))
    if knn is not None and knn.state == TaskState.SUCCEEDED and knn.summary:
        for row in knn.summary.get("knn", []):
            if not any(k.policy_id == roles["train"] and k.env == row["env"]
                       for k in results.knn):
                results.knn.append(KnnResult(
                    policy_id=roles["train"], env=row["env"], k=row["k"], tau=row["tau"],
                    action_chunks=np.asarray(row["action_chunks"], dtype=float),
                    target_share=np.asarray(row["target_share"], dtype=float)))


#: rate of the rollouts' behaviour curves: the default of
#: cotrainctl.evaluate.protocol.RolloutConfig, which the eval kind uses (tests keep them equal)
BEHAVIOUR_HZ = 1.0


def training_datasets(session: Session, name: str) -> dict[str, str]:
    """``target``/``sim`` → the finished dataset task with the most episodes that the sweep's
    trainings read (the D_T and D_S whose demos a report sets beside the rollouts)."""
    sweep = find_sweep(session, name)
    trains = select(CellTaskModel.task_id).join(
        CellModel, CellModel.id == CellTaskModel.cell_id
    ).where(CellModel.sweep_id == sweep.id, CellTaskModel.role == "train")
    rows = session.execute(
        select(EdgeModel.role, TaskModel.id, TaskModel.params)
        .join(TaskModel, TaskModel.id == EdgeModel.input_id)
        .where(EdgeModel.task_id.in_(trains), EdgeModel.role.in_(("target", "sim")),
               TaskModel.kind == "dataset", TaskModel.state == TaskState.SUCCEEDED)
    ).all()
    best: dict[str, tuple[int, str]] = {}
    for role, task_id, params in rows:
        size = int((params or {}).get("n_episodes") or 0)
        if role not in best or (size, task_id) > best[role]:
            best[role] = (size, task_id)
    return {role: task_id for role, (_, task_id) in best.items()}


def sweep_policy_tasks(session: Session, sweep_id: int, policy_kinds: Collection[str],
                       ) -> list[tuple[TaskModel, CellCoords]]:
    """Each policy task of a sweep's cells (:func:`policy_roles`) with the coordinates of the
    first cell that names it, in cell order (cells without coordinates train no policy)."""
    cells = list(session.scalars(select(CellModel).where(CellModel.sweep_id == sweep_id)
                                 .order_by(CellModel.index)))
    roles: dict[int, dict[str, str]] = defaultdict(dict)
    kinds: dict[int, dict[str, str]] = defaultdict(dict)
    for part in chunks([c.id for c in cells]):
        for cell_id, role, task_id, kind in session.execute(
                select(CellTaskModel.cell_id, CellTaskModel.role, CellTaskModel.task_id,
                       TaskModel.kind)
                .join(TaskModel, TaskModel.id == CellTaskModel.task_id)
                .where(CellTaskModel.cell_id.in_(part))):
            roles[cell_id][role] = task_id
            kinds[cell_id][role] = kind
    order: dict[str, CellCoords] = {}
    for cell in cells:
        if not cell.coords:
            continue
        coords = CellCoords.from_json(cell.coords)
        for role in policy_roles(kinds[cell.id], policy_kinds):
            order.setdefault(roles[cell.id][role], coords)
    tasks: dict[str, TaskModel] = {}
    for part in chunks(list(order)):
        tasks.update({t.id: t for t in session.scalars(
            select(TaskModel).where(TaskModel.id.in_(part)))})
    return [(tasks[task_id], coords) for task_id, coords in order.items() if task_id in tasks]


def metric_values(session: Session, task_ids: list[str]) -> dict[str, dict[int, dict[str, float]]]:
    """task id → step → metric name → value, every metric the tasks recorded."""
    values: dict[str, dict[int, dict[str, float]]] = defaultdict(lambda: defaultdict(dict))
    for part in chunks(task_ids):
        for task_id, name, step, value in session.execute(
                select(MetricModel.task_id, MetricModel.name, MetricModel.step,
                       MetricModel.value).where(MetricModel.task_id.in_(part))):
            values[task_id][int(step)][name] = float(value)
    return values
