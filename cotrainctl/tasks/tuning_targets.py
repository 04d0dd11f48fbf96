"""What ``cotrainctl tune`` measures, and the measuring of it.

A :class:`TuningTarget` is one policy as a training builds it: its config, batch size, thread
count (the cpus its ``train`` task asks for, which the worker gives torch) and device. The
targets of a plan are its ``train`` tasks' (one per distinct policy, batch, threads and
device); without a plan, the shipped presets'. :func:`tune_target` measures one with no time
limit and writes what it measured to the tuning cache (:mod:`cotrainctl.policy.tuning`), where
every later training on this machine finds it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from cotrainctl.tasks.train import TrainParams, policy_config_of, training_cpus


@dataclass(frozen=True)
class TuningTarget:
    """One policy to tune, as a training builds and runs it."""

    label: str
    config: Any
    batch_size: int
    threads: int
    device: str


@dataclass(frozen=True)
class TuningResult:
    """The choices of one target (layer → option), or why it was not tuned."""

    target: TuningTarget
    choices: dict[str, str]
    seconds: float
    skipped: str | None = None


def _label(p: TrainParams, threads: int) -> str:
    parts = [p.preset, p.observations]
    if p.observations == "pixels":
        parts.append(f"{p.encoder or 'resnet18'} {p.image_size}²")
    if p.down_dims:
        parts.append("U-Net " + "/".join(str(d) for d in p.down_dims))
    if p.strategy != "vanilla":
        parts.append(p.strategy)
    if p.policy_class != "diffusion":
        parts.insert(0, p.policy_class)
    return f"{' '.join(parts)}, batch {p.batch_size}, {threads} thread{'s' * (threads > 1)}"


def plan_targets(specs: Iterable[tuple[str, Mapping[str, Any]]]
                 ) -> tuple[list[TuningTarget], list[str]]:
    """The distinct targets of a plan's tasks, given as (kind, params), and a line for each
    training that cannot be tuned before it runs (a pixel policy whose image side comes from
    an imported dataset)."""
    targets: dict[tuple[str, int, int, str], TuningTarget] = {}
    skipped: list[str] = []
    for kind, params in specs:
        if kind != "train":
            continue  # a finetune trains its parent's policy
        p = TrainParams.model_validate(dict(params))
        if p.observations == "pixels" and p.image_size is None:
            skipped.append(f"{_label(p, training_cpus(p.observations))}: its image side comes "
                           "from its datasets")
            continue
        config = policy_config_of(p, p.image_size)
        threads = training_cpus(p.observations)
        key = (repr(config), p.batch_size, threads, p.device)
        targets.setdefault(key, TuningTarget(_label(p, threads), config, p.batch_size, threads,
                                             p.device))
    return list(targets.values()), skipped


def preset_targets(presets: Iterable[str], observations: Iterable[str],
                   batch_sizes: Iterable[int], device: str) -> list[TuningTarget]:
    """The diffusion policy of every preset × observation mode × batch size (preset sizes)."""
    from cotrainctl.policy.config import PolicyConfig

    targets = []
    for preset in presets:
        for mode in observations:
            config = PolicyConfig.from_preset(preset, observations=mode)
            threads = training_cpus(mode)
            for batch in batch_sizes:
                size = f" {config.image_size}²" if mode == "pixels" else ""
                targets.append(TuningTarget(
                    f"{preset} {mode}{size}, batch {batch}, {threads} "
                    f"thread{'s' * (threads > 1)}", config, batch, threads, device))
    return targets


def tune_target(target: TuningTarget, progress: Callable[[int, int], None] | None = None
                ) -> TuningResult:
    """Measure the kernel choices of ``target`` (no time limit) on its threads and device and
    write them to the tuning cache; shapes the cache already holds are not measured again."""
    import time

    import torch

    from cotrainctl.policy.registry import build_policy
    from cotrainctl.train.trainer import resolve_device

    try:
        device = resolve_device(target.device)
    except ValueError as error:
        return TuningResult(target, {}, 0.0, skipped=str(error))
    policy = build_policy(target.config, shape_only_normalizer(target.config))
    if not hasattr(policy, "tune"):
        return TuningResult(target, {}, 0.0, skipped="its policy class has no tunable kernels")
    previous = torch.get_num_threads()
    torch.set_num_threads(target.threads)
    try:
        policy.to(device).train()
        start = time.perf_counter()
        chosen = policy.tune(target.batch_size, mode="measure", budget_s=None,
                             progress=progress)
        return TuningResult(target, chosen, time.perf_counter() - start)
    finally:
        torch.set_num_threads(previous)


def shape_only_normalizer(config: Any) -> Any:
    """A normalizer of the fields a policy reads, fitted on made-up values: the tuning needs
    the layer shapes only."""
    import numpy as np

    from cotrainctl.data.normalizer import Normalizer

    dims = {"state": config.state_dim, "target": config.target_dim,
            "action": config.action_dim, "slider_state": config.slider_dim}
    values = {key: np.linspace(0.0, 1.0, 2 * dim).reshape(2, dim) for key, dim in dims.items()}
    return Normalizer.fit([values], list(dims))
