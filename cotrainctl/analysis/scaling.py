"""Scaling analyses of a sweep: plateaus in |D_S|, equivalent target data, power laws."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from cotrainctl.analysis.alpha import (
    AlphaCell,
    AlphaPoint,
    Baselines,
    Pooled,
    is_natural,
    is_plain,
)
from cotrainctl.analysis.power_laws import LineFit, PowerLawFit, fit_line_loglog, fit_power_law
from cotrainctl.analysis.results import PolicyResult
from cotrainctl.analysis.stats import (
    EquivalentData,
    PlateauTest,
    equivalent_multiplier_interval,
    equivalent_target_data,
    plateau_test,
)

METRICS = ("test_loss", "action_mse")


@dataclass(frozen=True)
class PlateauCurve:
    """Best success vs |D_S| for one (configuration, real, |D_T|) and its plateau test.

    Attributes:
        config: Configuration label.
        real: Real-world evaluations.
        target_demos: |D_T|.
        sim_demos: |D_S| values, increasing.
        best: Best-α pooled success per |D_S|.
        best_alpha: The best α per |D_S|.
        test: The plateau test, None with fewer than 2 sizes.
        equivalent: Equivalent target data per |D_S| (None where no target-only curve exists).
        target_only: |D_T| → pooled target-only success of this configuration.
        best_cotrained: Pooled success of the best α strictly between 0 and 1 per |D_S| (None
            where a cell has none); the success the equivalent-data multiplier matches.
    """

    config: str
    real: bool
    target_demos: int
    sim_demos: tuple[int, ...]
    best: tuple[Pooled, ...]
    best_alpha: tuple[float, ...]
    test: PlateauTest | None
    equivalent: tuple[EquivalentData | None, ...]
    target_only: dict[int, Pooled]
    best_cotrained: tuple[Pooled | None, ...] = ()
    #: 95% bootstrap interval of each multiplier (None where :attr:`equivalent` is None)
    equivalent_interval: tuple[tuple[float, float] | None, ...] = ()


def plateau_curves(
    cells: Iterable[AlphaCell], policies: list[PolicyResult], last: int = 3
) -> list[PlateauCurve]:
    """Best-α success vs |D_S| per (configuration, real, |D_T|), tested for a plateau.

    Args:
        cells: Cells from :func:`~cotrainctl.analysis.alpha.alpha_cells`.
        policies: All policies (for the target-only curve of each configuration).
        last: Largest sizes used by the plateau test.

    Returns:
        One curve per (configuration, real, |D_T|).
    """
    baselines = Baselines(policies)
    grouped: dict[tuple, list[AlphaCell]] = defaultdict(list)
    for cell in cells:
        grouped[(cell.config, cell.real, cell.target_demos)].append(cell)
    curves = []
    for (config, real, target_demos), members in grouped.items():
        key = members[0].key
        members.sort(key=lambda c: c.sim_demos)
        best_points = [c.best for c in members]
        pooled = tuple(p.pooled for p in best_points)
        test = None
        if len(members) >= 2:
            test = plateau_test(
                [c.sim_demos for c in members],
                [p.n_success for p in pooled],
                [p.n_trials for p in pooled],
                last=last,
            )
        baseline = baselines.target_only_curve(key, real)
        equivalent = tuple(
            _equivalent(
                baseline, target_demos, c.best_cotrained.success if c.best_cotrained else None
            )
            for c in members
        )
        intervals = tuple(
            _multiplier_interval(baseline, target_demos, c.best_cotrained)
            if found is not None else None
            for c, found in zip(members, equivalent, strict=True)
        )
        curves.append(
            PlateauCurve(
                config=config,
                real=real,
                target_demos=target_demos,
                sim_demos=tuple(c.sim_demos for c in members),
                best=pooled,
                best_alpha=tuple(p.alpha for p in best_points),
                test=test,
                equivalent=equivalent,
                target_only=baseline,
                best_cotrained=tuple(
                    c.best_cotrained.pooled if c.best_cotrained else None for c in members
                ),
                equivalent_interval=intervals,
            )
        )
    return sorted(curves, key=lambda c: (c.config != "vanilla", c.config, c.real, c.target_demos))


def _equivalent(
    baseline: dict[int, Pooled], target_demos: int, success: float | None
) -> EquivalentData | None:
    usable = {size: p for size, p in baseline.items() if p.n_trials}
    if success is None or not usable:
        return None
    return equivalent_target_data(
        list(usable), [p.success for p in usable.values()], target_demos, success
    )


def _multiplier_interval(
    baseline: dict[int, Pooled], target_demos: int, cotrained: AlphaPoint | None
) -> tuple[float, float] | None:
    usable = {size: p for size, p in baseline.items() if p.n_trials}
    if cotrained is None or not usable:
        return None
    return equivalent_multiplier_interval(
        list(usable), [p.n_success for p in usable.values()],
        [p.n_trials for p in usable.values()], target_demos,
        cotrained.pooled.n_success, cotrained.pooled.n_trials,
    )


@dataclass(frozen=True)
class PowerLawPoints:
    """Points of one metric for the power-law fit, one per policy (or per checkpoint)."""

    metric: str
    sim_demos: np.ndarray
    target_demos: np.ndarray
    values: np.ndarray
    selection: str
    #: the policy each point comes from (several points per policy with all checkpoints)
    groups: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))


def power_law_points(
    policies: Iterable[PolicyResult], metric: str, all_checkpoints: bool = False
) -> PowerLawPoints:
    """Collect (|D_S|, |D_T|, metric) points of plain cotrained policies.

    Policies trained at the natural α are used when there are any (as in the paper); else
    every plain policy with 0 < α < 1. Real-world and simulated evaluations are not mixed:
    simulated ones are used when both exist.

    Args:
        policies: Evaluated policies.
        metric: ``"test_loss"`` or ``"action_mse"``.
        all_checkpoints: Use every checkpoint of the metric's curve instead of the chosen one.

    Returns:
        The points (possibly none).
    """
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
    plain = {
        p.policy_id: p
        for p in policies
        if is_plain(p) and p.target_demos and p.sim_demos and 0.0 < p.alpha < 1.0
    }
    candidates = list(plain.values())
    if any(not p.real for p in candidates):
        candidates = [p for p in candidates if not p.real]
    natural = [p for p in candidates if is_natural(p)]
    selection = "natural α" if natural else "all cotrained α"
    chosen = natural or candidates
    rows: list[tuple[int, int, float]] = []
    groups: list[str] = []
    for policy in chosen:
        curve = getattr(policy, f"{metric}_curve")
        value = getattr(policy, metric)
        values = list(curve.values()) if all_checkpoints and curve else [value]
        kept = [float(v) for v in values if v is not None and v > 0]
        rows.extend((int(policy.sim_demos or 0), int(policy.target_demos or 0), v) for v in kept)
        groups.extend([policy.policy_id] * len(kept))
    array = np.asarray(rows, dtype=float).reshape(-1, 3)
    return PowerLawPoints(
        metric=metric,
        sim_demos=array[:, 0],
        target_demos=array[:, 1],
        values=array[:, 2],
        selection=selection + (", all checkpoints" if all_checkpoints else ", chosen checkpoint"),
        groups=np.asarray(groups, dtype=object),
    )


@dataclass(frozen=True)
class PowerLawSummary:
    """The joint fit and one line per |D_T| for one metric."""

    points: PowerLawPoints
    joint: PowerLawFit | None
    lines: dict[int, LineFit]
    problem: str | None


def power_law_summary(
    policies: list[PolicyResult], metric: str, n_bootstrap: int = 1000, seed: int = 0,
    all_checkpoints: bool = False,
) -> PowerLawSummary:
    """Fit L = c·|D_S|^a·|D_T|^b and per-|D_T| lines in |D_S| for one metric.

    With ``all_checkpoints`` every checkpoint is a point and the bootstrap resamples policies
    (a cluster bootstrap), so the intervals do not treat one policy's checkpoints as
    independent. Returns a summary whose ``problem`` says why a fit is missing (too few
    points, sizes).
    """
    points = power_law_points(policies, metric, all_checkpoints=all_checkpoints)
    lines: dict[int, LineFit] = {}
    for size in sorted(set(points.target_demos.astype(int).tolist())):
        mask = points.target_demos == size
        if len(set(points.sim_demos[mask].tolist())) >= 2:
            lines[size] = fit_line_loglog(points.sim_demos[mask], points.values[mask])
    try:
        joint = fit_power_law(
            points.sim_demos, points.target_demos, points.values, n_bootstrap=n_bootstrap,
            seed=seed, groups=points.groups if len(points.groups) else None,
        )
        problem = None
    except ValueError as error:
        joint, problem = None, str(error)
    return PowerLawSummary(points=points, joint=joint, lines=lines, problem=problem)
