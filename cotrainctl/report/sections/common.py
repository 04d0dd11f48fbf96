"""Helpers and notes that several sections share: measures, the tie rule's texts, names."""

from __future__ import annotations

import math
from collections.abc import Sequence

from cotrainctl.analysis.alpha import (
    VERDICT_BEST,
    VERDICT_TIE,
    AlphaCell,
    AlphaPoint,
    Pooled,
    config_label,
)
from cotrainctl.analysis.offline import OfflineCell
from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.table import Measure

MAX_GROUP_FIGURES = 6
MAX_KNN_PANELS = 4
MAX_BEHAVIOUR_POLICIES = 8
SE_NOTE = (
    "± is the standard error sqrt(p(1−p)/n) over the pooled trials of all seeds; (n=…, k seeds) "
    "gives the trials and the training seeds (policies) behind each rate."
)
#: What a cell shows instead of a best α when the best does not beat the runner-up beyond 2 SE.
TIE_TEXT = "tie within SE"
TIE_NOTE = (
    "★ only where the best α's success exceeds the runner-up's by more than 2 × the standard "
    "error of the difference, sqrt(SE₁² + SE₂²), with SEs from p̃ = (s+1)/(n+2) so that 0 % or "
    "100 % is not taken as exact; otherwise the best α reads 'tie within SE' and no α is starred."
)
NO_SIGNAL_NOTE = (
    "— : no α succeeded in this cell, or every α reached the same success rate (no signal to rank)."
)
OFFLINE_NAMES = {"action_mse": "target action MSE", "test_loss": "target test loss"}
OFFLINE_SPEC = "#.3g"


def pooled_measure(pooled: Pooled | None, markers: str = "") -> Measure:
    """A pooled success rate with its SE, markers, trials and seeds (NaN without trials)."""
    if pooled is None or not pooled.n_trials:
        return Measure(math.nan)
    return Measure(
        pooled.success, pooled.se, markers, n_trials=pooled.n_trials, n_seeds=pooled.n_seeds
    )


def measure(point: AlphaPoint | None, markers: str = "") -> Measure:
    """An α point's pooled success as a table measure (NaN without a point or trials)."""
    return pooled_measure(None if point is None else point.pooled, markers)


def baseline_measure(pooled: Pooled | None) -> Measure | None:
    """A baseline's measure, None (shown as —) when there is no baseline with trials."""
    return pooled_measure(pooled) if pooled is not None and pooled.n_trials else None


def best_alpha_text(cell: AlphaCell) -> str:
    """The best α's label, ``"tie within SE"`` when it does not beat the runner-up beyond 2 SE,
    ``"—"`` when the α values do not differ at all."""
    if cell.verdict == VERDICT_BEST:
        return cell.best.alpha_label
    return TIE_TEXT if cell.verdict == VERDICT_TIE else "—"


def eval_name(real: bool) -> str:
    """Where a policy was evaluated: ``"real"`` or ``"sim"``."""
    return "real" if real else "sim"


def slug(text: str) -> str:
    """``text`` as a file-name part: lower-case ASCII letters and digits joined by ``_``."""
    cleaned = "".join(ch if ch.isascii() and ch.isalnum() else "_" for ch in text.lower())
    return "_".join(part for part in cleaned.split("_") if part) or "x"


def policy_name(results: SweepResults, policy_id: str) -> str:
    """A readable name of a policy from its cell, e.g. ``|D_T|=50 |D_S|=500 α=0.75 vanilla``."""
    policy = results.policy(policy_id)
    if policy is None:
        return policy_id[:12]
    return (
        f"|D_T|={policy.target_demos} |D_S|={policy.sim_demos} α={policy.alpha_label} "
        f"{config_label(policy)}"
    )


def alpha_columns(cells: Sequence[AlphaCell] | Sequence[OfflineCell]) -> list[str]:
    """The α labels of the cells' points in increasing α, ``natural`` before the first α > 0."""
    labels: dict[str, float] = {}
    for cell in cells:
        for point in cell.points:
            if point.alpha_label != "natural":
                labels.setdefault(point.alpha_label, point.alpha)
    ordered = sorted(labels, key=lambda label: labels[label])
    if any(cell.natural for cell in cells):
        position = next((i for i, label in enumerate(ordered) if labels[label] > 0), len(ordered))
        ordered.insert(position, "natural")
    return ordered


def sizes_text(values: Sequence[int]) -> str:
    """Distinct sizes as a sorted set, e.g. ``{10, 50}``."""
    return "{" + ", ".join(str(v) for v in sorted(set(values))) + "}"
