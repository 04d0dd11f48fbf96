"""Build :class:`~cotrainctl.analysis.results.PolicyResult` records from task outputs.

The store keeps, per evaluation, the eval task's summary (best checkpoint and a per-checkpoint
table of trials and successes) and its keyed ``trials`` records, and per training task its
metrics (``test_loss`` and ``action_mse`` per checkpoint step, and in newer stores their window
SEs ``*_se`` and the stand-still baseline ``stand_still_mse``). These functions turn those plain
dicts into the report's input, so reading the store stays a thin query layer.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from cotrainctl.analysis.results import EXTRA_OFFLINE_METRICS, PolicyResult
from cotrainctl.settings.coords import CellCoords

#: The training metrics read per checkpoint step; all but the first two are absent in older
#: stores (their fields then stay None / empty).
CURVE_METRICS = ("test_loss", "action_mse", *EXTRA_OFFLINE_METRICS)
#: Keys a training task may record about where it ran (its summary, or ``policy.json``).
TRAINING_KEYS = ("device", "device_name", "torch_threads")


def training_environment(record: Mapping[str, Any] | None) -> dict[str, Any]:
    """``device``, ``device_name`` and ``torch_threads`` from a training task's summary or
    ``policy.json``.

    The keys are read at the top level, else from an ``environment`` block, else from the
    ``metrics`` block: either flat or keyed by checkpoint step (the last step that has them).

    Args:
        record: The training task's summary or its ``policy.json``; None when unknown.

    Returns:
        The keys found (possibly none).
    """
    if not record:
        return {}
    found: dict[str, Any] = {}
    for block in _training_blocks(record):
        for key in TRAINING_KEYS:
            if key not in found and block.get(key) is not None:
                found[key] = block[key]
    return found


def _training_blocks(record: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    """The mappings that may hold the training keys, most specific first."""
    blocks: list[Mapping[str, Any]] = [record]
    environment = record.get("environment")
    if isinstance(environment, Mapping):
        blocks.append(environment)
    metrics = record.get("metrics")
    if isinstance(metrics, Mapping):
        blocks.append(metrics)
        steps = [k for k, v in metrics.items() if isinstance(v, Mapping) and str(k).isdigit()]
        blocks.extend(metrics[k] for k in sorted(steps, key=lambda k: -int(k)))
    return blocks


def _best_entry(summary: Mapping[str, Any]) -> tuple[str, Mapping[str, Any]]:
    best = summary.get("best_checkpoint")
    table = summary.get("per_checkpoint") or {}
    if best is None or str(best) not in {str(k) for k in table}:
        raise ValueError(
            f"eval summary must name best_checkpoint among per_checkpoint "
            f"({', '.join(map(str, table)) or 'none'}), got {best!r}"
        )
    entry = next(v for k, v in table.items() if str(k) == str(best))
    return str(best), entry


def _step(checkpoint: str) -> int | None:
    return int(checkpoint) if checkpoint.isdigit() else None


def policy_result_from_eval(
    policy_id: str,
    eval_id: str,
    coords: CellCoords,
    summary: Mapping[str, Any],
    trials: Iterable[Mapping[str, Any]] = (),
    metrics: Mapping[str, Mapping[int, float]] | None = None,
    real: bool = False,
    training: Mapping[str, Any] | None = None,
    finetune: str | None = None,
    variant: str | None = None,
) -> PolicyResult:
    """One evaluated policy from its eval summary, trial records and training metrics.

    Args:
        policy_id: Id of the train/finetune task.
        eval_id: Id of the eval task.
        coords: The cell the policy was trained in.
        summary: The eval task's summary: ``best_checkpoint`` and ``per_checkpoint``
            (checkpoint → ``{"n": trials, "successes": …}``).
        trials: Trial records (``checkpoint``, ``success``, ``failure_reason``, ``behaviour``);
            only those of the best checkpoint are used.
        metrics: Training metric name → {checkpoint step: value}; ``test_loss``,
            ``action_mse``, their window SEs ``test_loss_se`` / ``action_mse_se``,
            ``stand_still_mse`` and ``stand_still_mse_se`` are read (any may be absent).
        real: Operator-judged real-world trials.
        training: The training task's summary or ``policy.json``; its ``device`` and
            ``torch_threads`` are kept (see :func:`training_environment`).
        finetune: ``"sim_only"`` or ``"cotrain"`` for a finetuned policy.
        variant: the shift variant of the cell's sim data, if any.

    Returns:
        The record, with the metrics at the best checkpoint where its step has them.
    """
    best, entry = _best_entry(summary)
    at_best = [t for t in trials if str(t.get("checkpoint")) == best]
    failures = Counter(
        str(t.get("failure_reason") or "unknown") for t in at_best if not t.get("success")
    )
    curves = {
        name: {int(step): float(v) for step, v in (metrics or {}).get(name, {}).items()}
        for name in CURVE_METRICS
    }
    step = _step(best)
    at_step = {
        name: curve.get(step) if step is not None else None for name, curve in curves.items()
    }
    return PolicyResult(
        policy_id=policy_id,
        eval_id=eval_id,
        coords=coords,
        finetune=finetune,
        variant=variant,
        n_trials=int(entry["n"]),
        n_success=int(entry["successes"]),
        real=real,
        best_checkpoint=step,
        failure_reasons=dict(failures),
        test_loss=at_step["test_loss"],
        action_mse=at_step["action_mse"],
        test_loss_curve=curves["test_loss"],
        action_mse_curve=curves["action_mse"],
        behaviour_curves=[
            np.asarray(t["behaviour"], dtype=float) for t in at_best if t.get("behaviour")
        ],
        training=training_environment(training),
        test_loss_se=at_step["test_loss_se"],
        action_mse_se=at_step["action_mse_se"],
        stand_still_mse=at_step["stand_still_mse"],
        stand_still_mse_se=at_step["stand_still_mse_se"],
        test_loss_se_curve=curves["test_loss_se"],
        action_mse_se_curve=curves["action_mse_se"],
        stand_still_mse_curve=curves["stand_still_mse"],
        stand_still_mse_se_curve=curves["stand_still_mse_se"],
    )
