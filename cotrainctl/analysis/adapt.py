"""Build :class:`~cotrainctl.analysis.results.PolicyResult` records from task outputs.

The store keeps, per evaluation, the eval task's summary (best checkpoint and a per-checkpoint
table of trials and successes) and its keyed ``trials`` records, and per training task its
metrics (``test_loss`` and ``action_mse`` per checkpoint step). These functions turn those plain
dicts into the report's input, so reading the store stays a thin query layer.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from cotrainctl.analysis.results import PolicyResult

CURVE_METRICS = ("test_loss", "action_mse")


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
    cell: Mapping[str, Any],
    summary: Mapping[str, Any],
    trials: Iterable[Mapping[str, Any]] = (),
    metrics: Mapping[str, Mapping[int, float]] | None = None,
    real: bool = False,
) -> PolicyResult:
    """One evaluated policy from its eval summary, trial records and training metrics.

    Args:
        policy_id: Id of the train/finetune task.
        eval_id: Id of the eval task.
        cell: The cell dict (see :mod:`cotrainctl.analysis.results`).
        summary: The eval task's summary: ``best_checkpoint`` and ``per_checkpoint``
            (checkpoint → ``{"n": trials, "successes": …}``).
        trials: Trial records (``checkpoint``, ``success``, ``failure_reason``, ``behaviour``);
            only those of the best checkpoint are used.
        metrics: Training metric name → {checkpoint step: value}; ``test_loss`` and
            ``action_mse`` are read.
        real: Operator-judged real-world trials.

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
    return PolicyResult(
        policy_id=policy_id,
        eval_id=eval_id,
        cell=dict(cell),
        n_trials=int(entry["n"]),
        n_success=int(entry["successes"]),
        real=real,
        best_checkpoint=step,
        failure_reasons=dict(failures),
        test_loss=curves["test_loss"].get(step) if step is not None else None,
        action_mse=curves["action_mse"].get(step) if step is not None else None,
        test_loss_curve=curves["test_loss"],
        action_mse_curve=curves["action_mse"],
        behaviour_curves=[
            np.asarray(t["behaviour"], dtype=float) for t in at_best if t.get("behaviour")
        ],
    )
