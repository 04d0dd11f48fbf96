"""The ``train`` and ``finetune`` kinds: glue between the platform and :mod:`cotrainctl.train`.

``train`` cotrains a policy on a target and a sim dataset mixed with probability α (α is
already resolved by the planner; ``natural`` becomes |D_T| / (|D_T| + |D_S|)). Inputs by role:
``target``, ``sim`` (absent in a target-only study) and ``test`` (the held-out target test
dataset). The normalizer is either fitted on the union of the training datasets given (one
normalizer per cell: the planner gives both whatever α is, and at α = 0 or 1 the unused one
contributes only its low-dimensional fields to that fit), or, with ``normalizer_bounds``, fixed
by those bounds (a scenario's workspace: the same for every cell, so an α = 0 or 1 task needs
only the dataset it samples). ``finetune`` continues a ``train`` task's latest EMA weights on
the target data only (the planner passes the parent's lr × 0.1).

Both checkpoint into the workdir and resume from it. When done, the output folder holds::

    checkpoints/<step>/   config.json, policy.safetensors, checkpoint.json (one per checkpoint)
    checkpoints/latest/   the same for the final step
    policy.json           checkpoint steps, policy config, data task ids, offline metrics

Experiment trackers (``$COTRAINCTL_TRACKERS``, which ``cotrainctl run --tracker`` and the runner
profile set; :mod:`cotrainctl.train.trackers`) get one run per task, named by its kind, id and
cell coordinates, writing into the workdir (``tb/``, ``mlruns/``, ``wandb/``). They are an
execution setting like the device threads: never a param, so never part of the task id.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

from pydantic import ConfigDict, Field, field_validator, model_validator

from cotrainctl.errors import TaskError
from cotrainctl.policy.config import check_alpha
from cotrainctl.settings.common import require_given
from cotrainctl.settings.policy import PolicySettings, PolicyShape
from cotrainctl.settings.train import TrainSettings
from cotrainctl.tasks.base import (
    POLICY,
    Resources,
    TaskContext,
    TaskKind,
    TaskParams,
    TaskResult,
    WorkEstimate,
)
from cotrainctl.tasks.dataset_view import open_dataset

POLICY_FILE = "policy.json"
#: rough seconds per optimizer step at batch 64, for the time request (cpu, cuda)
_STEP_SECONDS: dict[str, tuple[float, float]] = {
    "tiny": (0.6, 0.05),
    "small": (2.0, 0.08),
    "paper": (5.0, 0.15),
}
_MEMORY_GB: dict[str, float] = {"tiny": 4.0, "small": 8.0, "paper": 16.0}
#: the same for state-observation policies (no vision encoders: a U-Net over 16 steps only)
_STATE_STEP_SECONDS: dict[str, tuple[float, float]] = {
    "tiny": (0.15, 0.02),
    "small": (0.5, 0.03),
    "paper": (1.5, 0.05),
}


class FieldBounds(TaskParams):
    """The fixed minimum and maximum of one normalized field, per dimension."""

    min: tuple[Annotated[float, Field(allow_inf_nan=False)], ...] = Field(min_length=1,
                                                                          max_length=64)
    max: tuple[Annotated[float, Field(allow_inf_nan=False)], ...] = Field(min_length=1,
                                                                          max_length=64)

    @model_validator(mode="after")
    def _ordered(self) -> FieldBounds:
        if len(self.min) != len(self.max) or any(
                low > high for low, high in zip(self.min, self.max, strict=True)):
            raise ValueError(f"bounds need min <= max of one length; got min {list(self.min)}, "
                             f"max {list(self.max)}")
        return self


class TrainParams(TaskParams, TrainSettings, PolicySettings):
    """Params of one cotraining run (one cell of a sweep, one seed): the training and policy
    settings (:mod:`cotrainctl.settings`), the mixing ratio, the strategy's weights as the
    planner resolves them, and what an adaptive sweep or a workspace normalizer adds."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    #: the strategies' weights (the recipe's λ becomes the weight its strategy names)
    cfg_weight: float = Field(default=0.0, ge=0.0, le=1000.0, allow_inf_nan=False)
    mmd_lambda: float = Field(default=0.01, ge=0.0, le=1000.0, allow_inf_nan=False)
    mmd_bandwidths: tuple[Annotated[float, Field(gt=0.0, le=1e6, allow_inf_nan=False)], ...] = (
        0.25, 0.5, 1.0, 2.0, 4.0)
    adversarial_lambda: float = Field(default=0.01, ge=0.0, le=1000.0, allow_inf_nan=False)
    #: the mixing ratio; None when ``alpha_from`` names where to read it
    alpha: float | None = None
    #: α search trials: ``ask:<j>`` trains at slot j of the ``ask`` input (an ``alpha_ask``)
    alpha_from: str | None = Field(default=None, pattern=r"^ask:\d+$")
    #: adaptive sweeps: end this rung at ``stop_at`` steps of the ``steps`` schedule (None:
    #: train to ``steps``); inputs ``parent`` (the previous rung) and ``gate`` (its ``select``)
    stop_at: int | None = Field(default=None, gt=0, le=10_000_000)
    #: field → fixed bounds of the normalizer (``train.normalizer: workspace``); None fits it
    #: on the training datasets given. Planned only when set, so other tasks keep their ids
    normalizer_bounds: dict[str, FieldBounds] | None = Field(default=None, max_length=16)

    @field_validator("alpha")
    @classmethod
    def _alpha(cls, value: float | None) -> float | None:
        return value if value is None else check_alpha(value)

    @model_validator(mode="after")
    def _given(self) -> TrainParams:
        require_given(self, TrainSettings.given, "a train task")
        return self

    @model_validator(mode="after")
    def _one_alpha(self) -> TrainParams:
        if (self.alpha is None) == (self.alpha_from is None):
            raise ValueError("give alpha (a number in [0, 1]) or alpha_from ('ask:<slot>'), "
                             f"exactly one; got alpha={self.alpha!r}, "
                             f"alpha_from={self.alpha_from!r}")
        return self


class FinetuneParams(TaskParams, TrainSettings, PolicyShape):
    """Params of finetuning a trained policy on the target data: the training settings (its lr
    is the recipe's lr × the finetune's ``lr_scale``) and the parent policy's shape (what the
    finetune asks of a runner)."""

    @model_validator(mode="after")
    def _given(self) -> FinetuneParams:
        require_given(self, TrainSettings.given, "a finetune task")
        return self


def step_seconds(preset: str, device: str, batch_size: int, observations: str = "pixels"
                 ) -> float:
    """The prior seconds of one training step (the tables above, scaled by the batch)."""
    cpu_s, gpu_s = (_STATE_STEP_SECONDS if observations == "state" else _STEP_SECONDS)[preset]
    return (gpu_s if device == "cuda" else cpu_s) * max(1.0, batch_size / 64)


def _estimate(preset: str, device: str, steps: int, batch_size: int, observations: str,
              ) -> WorkEstimate:
    return WorkEstimate(units=steps, group=(preset, observations, device, batch_size),
                        prior_s=step_seconds(preset, device, batch_size, observations))


def training_cpus(observations: str) -> int:
    """The cpus (and so the torch threads) a training asks for: one for a state policy, two
    for a pixel policy (see :func:`_resources`)."""
    return 1 if observations == "state" else 2


def _resources(preset: str, device: str, steps: int, batch_size: int,
               observations: str = "pixels") -> Resources:
    """The request of one training. A state policy's small convolutions gain little from a
    second thread, so it asks for one cpu and two of them train side by side on two cores."""
    state = observations == "state"
    per_step = step_seconds(preset, device, batch_size, observations)
    return Resources(
        cpus=training_cpus(observations),
        gpus=1 if device == "cuda" else 0,
        memory_gb=2.0 if state else _MEMORY_GB[preset],
        time_min=max(30, int(steps * per_step / 60 * 1.5) + 10),
    )


def _load_windows(ctx: TaskContext, role: str, keys: list[str]) -> Any:
    from cotrainctl.data.sequence import WindowData

    artifact = ctx.input(role)
    try:
        return WindowData.from_dataset(open_dataset(artifact), keys)
    except ValueError as error:
        raise TaskError(f"input '{role}': {error}") from None


def _load_training_data(ctx: TaskContext, roles: list[str], policy_config: Any) -> Any:
    """Test, target and sim windows; a dataset α does not sample only joins the normalizer
    (the planner gives none with fixed normalizer bounds)."""
    from cotrainctl.policy.model import normalized_fields
    from cotrainctl.train.trainer import TrainData, data_keys

    keys = data_keys(policy_config)
    data = TrainData(test=_load_windows(ctx, "test", keys))
    for role in ("target", "sim"):
        if role in roles:
            setattr(data, role, _load_windows(ctx, role, keys))
        elif role in ctx.inputs:
            fields = list(normalized_fields(policy_config))
            data.normalizer_only.append(_load_windows(ctx, role, fields))
    return data


def fixed_normalizer(bounds: Mapping[str, FieldBounds] | None, policy_config: Any) -> Any:
    """The normalizer of fixed ``bounds`` over the fields the policy normalizes; None without
    bounds (the trainer then fits one on its datasets)."""
    if bounds is None:
        return None
    from cotrainctl.data.normalizer import Normalizer
    from cotrainctl.policy.model import normalized_fields

    try:
        return Normalizer.from_bounds({key: (b.min, b.max) for key, b in bounds.items()},
                                      normalized_fields(policy_config))
    except ValueError as error:
        raise TaskError(f"normalizer_bounds: {error}") from None


#: the input roles of ``train.normalizer: sweep``: the sweep's largest datasets
SWEEP_NORMALIZER_ROLES = ("normalizer_target", "normalizer_sim")


def sweep_normalizer(ctx: TaskContext, policy_config: Any) -> Any:
    """The normalizer fitted on the ``normalizer_target`` / ``normalizer_sim`` inputs (the
    sweep's largest datasets, ``train.normalizer: sweep``); None when the task has neither."""
    roles = [role for role in SWEEP_NORMALIZER_ROLES if role in ctx.inputs]
    if not roles:
        return None
    from cotrainctl.data.normalizer import Normalizer
    from cotrainctl.policy.model import normalized_fields

    fields = list(normalized_fields(policy_config))
    return Normalizer.fit([_load_windows(ctx, role, fields).arrays for role in roles], fields)


def _image_size(ctx: TaskContext, roles: list[str]) -> int:
    shape = open_dataset(ctx.input(roles[0])).image_shape()
    if shape[0] != shape[1]:
        raise TaskError(
            f"input '{roles[0]}' has {shape[0]}x{shape[1]} images; the policy needs "
            "square images: re-import it with `cotrainctl import PATH --image-size N,N` (resize "
            "and centre crop)"
        )
    return int(shape[0])


def _check_roles(ctx: TaskContext, alpha: float) -> list[str]:
    roles = []
    if alpha > 0:
        roles.append("target")
    if alpha < 1:
        roles.append("sim")
    missing = [r for r in [*roles, "test"] if r not in ctx.inputs]
    if missing:
        raise TaskError(
            f"task {ctx.task_id} (alpha={alpha}) needs input(s) "
            f"{', '.join(missing)}; got {', '.join(sorted(ctx.inputs)) or 'none'}"
        )
    return roles


def _asked_alpha(p: TrainParams, ctx: TaskContext) -> TrainParams:
    """``p`` with α read from its ``ask`` input when ``alpha_from`` names a slot of it."""
    if p.alpha_from is None:
        return p
    from cotrainctl.tasks.alpha_search import asked_alpha

    if "ask" not in ctx.inputs:
        raise TaskError(f"task {ctx.task_id} (alpha_from={p.alpha_from}) needs input 'ask'; "
                        f"got {', '.join(sorted(ctx.inputs)) or 'none'}")
    alpha = asked_alpha(ctx.input("ask").path, int(p.alpha_from.split(":", 1)[1]))
    return p.model_copy(update={"alpha": alpha})


def _progress_reporter(ctx: TaskContext) -> Any:
    def report(progress: Any) -> None:
        ctx.progress(
            progress.step,
            progress.steps,
            loss=round(progress.loss, 6),
            samples_per_s=round(progress.samples_per_s, 2),
        )

    return report


def _demos(ctx: TaskContext, role: str) -> int | None:
    """Episodes of an input dataset (|D_T|, |D_S| of the cell), None without that input."""
    if role not in ctx.inputs:
        return None
    try:
        return int(open_dataset(ctx.input(role)).n_episodes)
    except (OSError, ValueError):
        return None


def _open_tracker(ctx: TaskContext, params: TaskParams, coords: dict[str, Any]) -> Any:
    """The trackers ``$COTRAINCTL_TRACKERS`` names, started for this task; None for none.

    The run is named by the kind, the task id and the cell's coordinates; the config holds the
    task's params and the coordinates, the tags the coordinates, so runs group by α, |D_T|,
    |D_S|, seed and strategy in every tracker.
    """
    from cotrainctl.train.trackers import TrackerError, open_trackers, trackers_from_env

    try:
        names = trackers_from_env()
        tracker = open_trackers(names, ctx.workdir)
    except TrackerError as error:
        raise TaskError(f"task {ctx.task_id}: {error}") from None
    if not tracker:
        return None
    shown = {"alpha": "a", "target_demos": "DT", "sim_demos": "DS", "seed": "seed"}
    name = " ".join([f"{ctx.kind}-{ctx.task_id[:12]}",
                     *(f"{short}={_short(coords[key])}" for key, short in shown.items()
                       if coords.get(key) is not None),
                     str(coords.get("strategy", ""))]).strip()
    tags = {"kind": ctx.kind, "task_id": ctx.task_id,
            **{key: str(value) for key, value in coords.items() if value is not None}}
    config = {**params.model_dump(mode="json"), **coords, "task_id": ctx.task_id,
              "kind": ctx.kind, "attempt": ctx.attempt}
    tracker.start(name, config, tags)
    return tracker


def _short(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _run_tracked(trainer: Any, tracker: Any, run: Any) -> Any:
    """``run()`` with the trainer's tracker finished afterwards, whatever happened."""
    if tracker is None:
        return run()
    try:
        result = run()
    except BaseException:
        tracker.finish(failed=True)
        raise
    tracker.finish()
    return result


def runtime_info(device: Any) -> dict[str, Any]:
    """Where a policy was trained (the trainer's resolved torch device): device, torch threads
    and versions (bit-exactness depends on all of them)."""
    import platform

    import torch

    name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor()
    return {"device": device.type, "device_name": name or platform.machine(),
            "torch_threads": torch.get_num_threads(), "torch_version": torch.__version__,
            "python_version": platform.python_version()}


def _publish(
    ctx: TaskContext, result: Any, policy_config: Any, data_ids: dict[str, str], device: Any
) -> TaskResult:
    from cotrainctl.train.checkpoint import publish_checkpoint
    from cotrainctl.version import code_version

    out = ctx.output_dir / "checkpoints"
    for step in result.checkpoint_steps:
        publish_checkpoint(result.checkpoint_root / str(step), out / str(step))
    final = result.checkpoint_steps[-1]
    publish_checkpoint(result.checkpoint_root / str(final), out / "latest")
    metrics = {str(k): v for k, v in sorted(result.metrics.items())}
    summary = {
        "checkpoints": result.checkpoint_steps,
        "latest": final,
        "policy": policy_config.to_dict(),
        "data": data_ids,
        "metrics": metrics,
        "code_version": code_version(),
        **runtime_info(device),
    }
    (ctx.output_dir / POLICY_FILE).write_text(json.dumps(summary, indent=1))
    last = result.metrics.get(final, {})
    return TaskResult(
        {
            "checkpoints": result.checkpoint_steps,
            "final_loss": result.final_loss,
            **{k: float(v) for k, v in last.items()},
            "device": summary["device"],
            "torch_threads": summary["torch_threads"],
        }
    )


def policy_config_of(p: TrainParams, image_size: int | None) -> Any:
    """The policy config a training with params ``p`` builds (``image_size``: its datasets'
    image side, None for a state policy). Raises :class:`TaskError` for sizes that do not fit.
    """
    from cotrainctl.policy.config import StrategyConfig

    strategy = StrategyConfig(
        name=p.strategy,
        cfg_drop_prob=p.cfg_drop_prob,
        cfg_weight=p.cfg_weight,
        mmd_lambda=p.mmd_lambda,
        mmd_bandwidths=tuple(p.mmd_bandwidths),
        adversarial_lambda=p.adversarial_lambda,
    )
    try:
        return p.policy_config(image_size, strategy)
    except ValueError as error:
        raise TaskError(str(error)) from None


class TrainTask(TaskKind):
    """Cotrain a diffusion policy from target and sim datasets."""

    name = "train"
    version = 2
    Params = TrainParams
    produces = frozenset({POLICY})

    def resources(self, params: TaskParams) -> Resources:
        p = self.params_of(params, TrainParams)
        return _resources(p.preset, p.device, p.steps, p.batch_size, p.observations)

    def estimate(self, params: TaskParams, inputs: Mapping[str, Mapping[str, Any]],
                 ) -> WorkEstimate:
        p = self.params_of(params, TrainParams)
        # a rung trains from its parent's stop_at (a pruned one less: an upper bound)
        start = int(inputs.get("parent", {}).get("stop_at") or 0)
        work = _estimate(p.preset, p.device, (p.stop_at or p.steps) - start, p.batch_size,
                         p.observations)
        if p.policy_class != "diffusion":  # another policy class trains at another speed
            work = WorkEstimate(units=work.units, group=(*work.group, p.policy_class),
                                prior_s=work.prior_s)
        return work

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        from cotrainctl.tasks import gates
        from cotrainctl.train.config import TrainerConfig
        from cotrainctl.train.trainer import Trainer

        p = _asked_alpha(self.params_of(params, TrainParams), ctx)
        pruned = gates.gate_entry(ctx, p.alpha, "pruned")
        if pruned is not None:
            return gates.publish_passthrough(ctx, pruned)
        roles = _check_roles(ctx, p.alpha)
        gates.seed_from_parent(ctx)
        pixels = p.observations == "pixels"
        policy_config = policy_config_of(
            p, (p.image_size or _image_size(ctx, roles)) if pixels else None)
        data = _load_training_data(ctx, roles, policy_config)
        config = TrainerConfig.of(p, alpha=p.alpha)
        data_ids = {role: ctx.input(role).task_id for role in ("target", "sim", "test")
                    if role in ctx.inputs}
        trainer = Trainer(
            policy_config,
            config,
            data,
            ctx.workdir,
            data_ids=data_ids,
            on_progress=_progress_reporter(ctx),
            on_metric=ctx.metric,
            normalizer=(fixed_normalizer(p.normalizer_bounds, policy_config)
                        or sweep_normalizer(ctx, policy_config)),
        )
        trainer.tracker = _open_tracker(ctx, p, {
            "alpha": p.alpha, "target_demos": _demos(ctx, "target"),
            "sim_demos": _demos(ctx, "sim"), "seed": p.seed, "strategy": p.strategy,
            **({"stop_at": p.stop_at} if p.stop_at is not None else {})})
        if p.stop_at is not None and p.stop_at < p.steps:
            stop_at = p.stop_at
            result = _run_tracked(trainer, trainer.tracker,
                                  lambda: gates.train_rung(trainer, stop_at))
            published = _publish(ctx, result, trainer.policy_config, data_ids, trainer.device)
            return gates.publish_rung(ctx, published, trainer, p.stop_at)
        result = _run_tracked(trainer, trainer.tracker, trainer.run)
        return _publish(ctx, result, trainer.policy_config, data_ids, trainer.device)


class FinetuneTask(TaskKind):
    """Continue a trained policy's EMA weights on the target data only: from the checkpoint
    its evaluation chose when the plan gives that evaluation (input ``selection``, as the paper
    finetunes the best checkpoint), else from its latest."""

    name = "finetune"
    version = 3
    Params = FinetuneParams
    produces = frozenset({POLICY})

    def resources(self, params: TaskParams) -> Resources:
        p = self.params_of(params, FinetuneParams)
        return _resources(p.preset, p.device, p.steps, p.batch_size, p.observations)

    def estimate(self, params: TaskParams, inputs: Mapping[str, Mapping[str, Any]],
                 ) -> WorkEstimate:
        p = self.params_of(params, FinetuneParams)
        return _estimate(p.preset, p.device, p.steps, p.batch_size, p.observations)

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        from cotrainctl.train.checkpoint import read_checkpoint
        from cotrainctl.train.config import TrainerConfig
        from cotrainctl.train.trainer import TrainData, Trainer, data_keys

        p = self.params_of(params, FinetuneParams)
        missing = [r for r in ("parent", "target", "test") if r not in ctx.inputs]
        if missing:
            raise TaskError(
                f"finetune task {ctx.task_id} needs input(s) {', '.join(missing)}; "
                f"got {', '.join(sorted(ctx.inputs)) or 'none'}"
            )
        parent = parent_checkpoint(ctx.input("parent").path,
                                   chosen_checkpoint(ctx.input("selection").path)
                                   if "selection" in ctx.inputs else None)
        policy_config = read_checkpoint(parent).config
        keys = data_keys(policy_config)
        data = TrainData(
            test=_load_windows(ctx, "test", keys), target=_load_windows(ctx, "target", keys)
        )
        config = TrainerConfig.of(p, alpha=1.0)
        data_ids = {role: ctx.input(role).task_id for role in ("parent", "target", "test")}
        data_ids["parent_checkpoint"] = parent.name
        trainer = Trainer(
            policy_config,
            config,
            data,
            ctx.workdir,
            data_ids=data_ids,
            on_progress=_progress_reporter(ctx),
            on_metric=ctx.metric,
            init_from=parent,
        )
        trainer.tracker = _open_tracker(ctx, p, {
            "alpha": 1.0, "target_demos": _demos(ctx, "target"), "seed": p.seed,
            "parent": ctx.input("parent").task_id, "parent_checkpoint": parent.name})
        result = _run_tracked(trainer, trainer.tracker, trainer.run)
        return _publish(ctx, result, trainer.policy_config, data_ids, trainer.device)


def parent_checkpoint(parent_dir: Path, step: str | None = None) -> Path:
    """A checkpoint of a train task's output folder: ``step`` (a step number, or ``latest``),
    by default the latest."""
    name = str(step) if step is not None else "latest"
    folder = Path(parent_dir) / "checkpoints" / name
    if not folder.exists():
        raise TaskError(
            f"parent {parent_dir} has no checkpoints/{name} (is it a train task's output?)"
        )
    return folder


def chosen_checkpoint(eval_dir: Path) -> str:
    """The checkpoint an evaluation chose (``best_checkpoint`` of its results.json)."""
    try:
        best = json.loads((Path(eval_dir) / "results.json").read_text())["best_checkpoint"]
    except (OSError, ValueError, KeyError, TypeError):
        raise TaskError(f"input 'selection' {eval_dir} has no results.json naming its "
                        "best_checkpoint (is it an eval task's output?)") from None
    return str(best)
