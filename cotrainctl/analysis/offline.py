"""Offline metrics per cell: held-out target action MSE and test loss of every α, no rollouts.

Success rates need evaluations; the target test (denoising) loss and the action MSE of fully
denoised actions on held-out target demos are recorded by training at every checkpoint. To
compare mixing ratios at the same training length, whichever checkpoint an evaluation chose,
each policy contributes its value at its *last* checkpoint (the largest step of its curve).

Intervals: the mean over a cell's seeds at one α carries the SE over those seeds; a single
seed carries the *window SE* training recorded with the metric (the SE of the mean over the
held-out test windows, the same windows and noise for every policy of a cell). The window SE
ignores the variance between training seeds, so it is a lower bound on the real uncertainty.
Beside the action MSE stands the *stand-still* baseline, the action MSE of a pusher that does
not move on the same windows; stores written before these were recorded have neither.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from cotrainctl.analysis.alpha import (
    VERDICT_BEST,
    VERDICT_NO_SIGNAL,
    VERDICT_TIE,
    config_key,
    config_label,
    is_natural,
    plain_key,
)
from cotrainctl.analysis.results import PolicyResult
from cotrainctl.analysis.stats import Difference, difference_se

#: Verdict of an offline cell where no α has two seeds: no SE, so no α can be crowned.
VERDICT_UNTESTED = "untested"

#: The offline metrics, in the order the report shows them.
OFFLINE_METRICS = ("action_mse", "test_loss")
#: The trivial baseline of the action MSE: the pusher stays where it is.
STAND_STILL_METRIC = "stand_still_mse"
#: Where a point's ± comes from.
SE_OVER_SEEDS = "seeds"
SE_OVER_WINDOWS = "windows"


@dataclass(frozen=True)
class OfflineValue:
    """One policy's metric at its last checkpoint.

    Attributes:
        policy_id: The training (or finetuning) task.
        step: The checkpoint's training step; None when the policy has no per-checkpoint curve
            and no recorded best checkpoint.
        value: The metric there.
        from_curve: True when taken from the per-checkpoint curve, False when the curve is
            empty and the value recorded at the evaluated checkpoint stands in.
        se: The window SE recorded with the value (the SE of its mean over the test windows,
            ``<metric>_se`` at the same step); None when not recorded.
    """

    policy_id: str
    step: int | None
    value: float
    from_curve: bool
    se: float | None = None


def last_checkpoint_value(policy: PolicyResult, metric: str) -> OfflineValue | None:
    """The metric at the policy's last training checkpoint, None when it was not recorded.

    The largest step of ``<metric>_curve`` is used; without a curve, the scalar ``<metric>``
    (recorded at the evaluated checkpoint) is the fallback. A non-finite value counts as not
    recorded. The window SE (``<metric>_se``) is taken from the same place; a missing or
    non-finite one is None.

    Args:
        policy: The policy.
        metric: ``"action_mse"``, ``"test_loss"`` or ``"stand_still_mse"``.

    Returns:
        The value and where it comes from, or None.
    """
    known = (*OFFLINE_METRICS, STAND_STILL_METRIC)
    if metric not in known:
        raise ValueError(f"metric must be one of {known}, got {metric!r}")
    curve: dict[int, float] = getattr(policy, f"{metric}_curve")
    se_curve: dict[int, float] = getattr(policy, f"{metric}_se_curve")
    if curve:
        step = max(curve)
        value = float(curve[step])
        if not math.isfinite(value):
            return None
        se = se_curve.get(step)
        return OfflineValue(policy.policy_id, step, value, from_curve=True, se=_finite(se))
    scalar = getattr(policy, metric)
    if scalar is None or not math.isfinite(scalar):
        return None
    return OfflineValue(
        policy.policy_id,
        policy.best_checkpoint,
        float(scalar),
        from_curve=False,
        se=_finite(getattr(policy, f"{metric}_se")),
    )


def _finite(value: float | None) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


@dataclass(frozen=True)
class OfflinePoint:
    """The policies (seeds) of one cell at one α, with their last-checkpoint values.

    Attributes:
        alpha: The mixing ratio.
        alpha_label: Its label (``"natural"``, ``"0.5"``).
        natural: True at the natural α.
        values: One per policy (seed).
        stand_still: The stand-still baseline recorded with those policies (action MSE only;
            empty for the test loss and where not recorded).
    """

    alpha: float
    alpha_label: str
    natural: bool
    values: tuple[OfflineValue, ...]
    stand_still: tuple[OfflineValue, ...] = ()

    @property
    def mean(self) -> float:
        """The mean over seeds."""
        return float(np.mean([v.value for v in self.values])) if self.values else math.nan

    @property
    def seed_se(self) -> float:
        """The standard error of the mean over seeds (NaN with fewer than two)."""
        if len(self.values) < 2:
            return math.nan
        data = np.array([v.value for v in self.values])
        return float(data.std(ddof=1) / math.sqrt(len(data)))

    @property
    def window_se(self) -> float:
        """A single seed's window SE (NaN when not recorded, or with several seeds)."""
        if len(self.values) != 1 or self.values[0].se is None:
            return math.nan
        return self.values[0].se

    @property
    def se(self) -> float:
        """The SE shown with the mean: over seeds with two or more, else the window SE.

        NaN for a single seed without a recorded window SE.
        """
        return self.seed_se if len(self.values) > 1 else self.window_se

    @property
    def se_source(self) -> str | None:
        """:data:`SE_OVER_SEEDS`, :data:`SE_OVER_WINDOWS` or None (no interval)."""
        if len(self.values) > 1:
            return SE_OVER_SEEDS
        return SE_OVER_WINDOWS if math.isfinite(self.window_se) else None

    @property
    def n_seeds(self) -> int:
        return len(self.values)

    @property
    def stand_still_mean(self) -> float:
        """The stand-still baseline of the point's test windows (NaN when not recorded)."""
        if not self.stand_still:
            return math.nan
        return float(np.mean([v.value for v in self.stand_still]))

    @property
    def stand_still_se(self) -> float:
        """The stand-still baseline's window SE (NaN when not recorded)."""
        ses = [v.se for v in self.stand_still if v.se is not None]
        return float(np.mean(ses)) if ses else math.nan

    @property
    def stand_still_margin(self) -> Difference | None:
        """Stand-still − mean with SE sqrt(SE² + SE_still²); None without a baseline.

        The stand-still SE counts as 0 where it was not recorded.
        """
        still = self.stand_still_mean
        if not self.values or not math.isfinite(still):
            return None
        still_se = self.stand_still_se if math.isfinite(self.stand_still_se) else 0.0
        return Difference(still - self.mean, difference_se(self.se, still_se))

    @property
    def no_better_than_still(self) -> bool | None:
        """True when the mean is not below the stand-still baseline by more than 2 SE.

        None when there is no baseline, or when the mean is below it but there is no SE to
        judge by how much (a single seed without a window SE).
        """
        margin = self.stand_still_margin
        if margin is None:
            return None
        if margin.value <= 0:
            return True
        if not margin.known:
            return None
        return not margin.positive

    @property
    def steps(self) -> tuple[int | None, ...]:
        """The distinct checkpoint steps of the values (None sorts first)."""
        return tuple(sorted({v.step for v in self.values}, key=lambda s: -1 if s is None else s))


@dataclass(frozen=True)
class OfflineCell:
    """Every α of one (configuration, |D_T|, |D_S|) cell for one offline metric.

    Attributes:
        config: Readable configuration label.
        target_demos: |D_T|.
        sim_demos: |D_S|.
        metric: ``"action_mse"`` or ``"test_loss"``.
        points: One per α, ordered by α.
        key: The configuration key.
        target_only: The α = 1 baseline (this cell's α = 1 policies, else target-only policies
            with the same |D_T| of the configuration, else plain vanilla ones); None without.
    """

    config: str
    target_demos: int
    sim_demos: int
    metric: str
    points: tuple[OfflinePoint, ...]
    key: tuple
    target_only: OfflinePoint | None

    @property
    def natural(self) -> OfflinePoint | None:
        return next((p for p in self.points if p.natural), None)

    @property
    def lowest(self) -> OfflinePoint | None:
        """The α with the lowest value (the smaller α on ties); None when every α ties."""
        if len({p.mean for p in self.points}) < 2:
            return None
        return min(self.points, key=lambda p: (p.mean, p.alpha))

    @property
    def runner_up(self) -> OfflinePoint | None:
        """The second-lowest value of the cell (None with fewer than two α)."""
        ordered = sorted(self.points, key=lambda p: (p.mean, p.alpha))
        return ordered[1] if len(ordered) > 1 else None

    @property
    def seed_sd(self) -> float:
        """Standard deviation between seeds, pooled over the α values that have several seeds.

        NaN when no α of the cell has two seeds.
        """
        groups = [np.array([v.value for v in p.values]) for p in self.points if len(p.values) > 1]
        degrees = sum(len(g) - 1 for g in groups)
        if not degrees:
            return math.nan
        return math.sqrt(sum(float(np.sum((g - g.mean()) ** 2)) for g in groups) / degrees)

    def point_se(self, point: OfflinePoint) -> float:
        """The SE of a point's mean used by the tie rule.

        Its own SE over seeds with two or more; a single seed takes the cell's pooled seed SD
        (:attr:`seed_sd`) where some α of the cell has several seeds, else its window SE
        (a lower bound: it ignores the variance between training seeds); NaN without either.
        """
        if len(point.values) > 1:
            return point.seed_se
        pooled = self.seed_sd / math.sqrt(max(len(point.values), 1))
        return pooled if math.isfinite(pooled) else point.window_se

    @property
    def se_basis(self) -> str | None:
        """What the tie rule's SEs come from: :data:`SE_OVER_SEEDS` where some α of the cell
        has several seeds, else :data:`SE_OVER_WINDOWS` where the window SEs were recorded,
        else None (no SE: the cell is untested)."""
        if math.isfinite(self.seed_sd):
            return SE_OVER_SEEDS
        if all(math.isfinite(p.window_se) for p in self.points):
            return SE_OVER_WINDOWS
        return None

    @property
    def stand_still(self) -> OfflinePoint | None:
        """The stand-still baseline of the cell's test windows as a point (mean over the cell's
        policies, which share the test set), None when not recorded."""
        values = tuple(v for p in self.points for v in p.stand_still)
        if not values:
            return None
        ses = [v.se for v in values if v.se is not None]
        value = OfflineValue(
            "stand-still",
            None,
            float(np.mean([v.value for v in values])),
            from_curve=True,
            se=float(np.mean(ses)) if ses else None,
        )
        return OfflinePoint(math.nan, "stand-still", False, (value,))

    @property
    def no_better_than_still(self) -> tuple[OfflinePoint, ...]:
        """The α values whose mean is not below the stand-still baseline by more than 2 SE."""
        return tuple(p for p in self.points if p.no_better_than_still)

    @property
    def margin(self) -> Difference | None:
        """Runner-up − lowest value with the SE of the difference (positive when separated)."""
        lowest, runner_up = self.lowest, self.runner_up
        if lowest is None or runner_up is None:
            return None
        return Difference(
            runner_up.mean - lowest.mean,
            difference_se(self.point_se(lowest), self.point_se(runner_up)),
        )

    @property
    def verdict(self) -> str:
        """``"best"``, ``"tie"`` (within 2 SE), ``"untested"`` (no SE: one seed per α and no
        window SE recorded) or ``"no signal"`` (every α has the same value)."""
        margin = self.margin
        if margin is None:
            return VERDICT_NO_SIGNAL
        if not margin.known:
            return VERDICT_UNTESTED
        return VERDICT_BEST if margin.positive else VERDICT_TIE

    @property
    def best(self) -> OfflinePoint | None:
        """:attr:`lowest` when it beats the runner-up by more than 2 SE, else None (no ★).

        The SE of an α with one seed is the cell's pooled seed SD (:attr:`seed_sd`), else its
        window SE; a cell with neither has no SE, and no best.
        """
        return self.lowest if self.verdict == VERDICT_BEST else None

    @property
    def best_cotrained(self) -> OfflinePoint | None:
        """The lowest value strictly between α = 0 and α = 1, None when the cell has none."""
        inner = [p for p in self.points if 0.0 < p.alpha < 1.0]
        return min(inner, key=lambda p: (p.mean, p.alpha)) if inner else None

    @property
    def ratio(self) -> float:
        """Lowest cotrained value / target-only value; below 1 means cotraining helped.

        NaN when the cell has no cotrained α or no target-only baseline, or the baseline is 0.
        """
        best, base = self.best_cotrained, self.target_only
        if best is None or base is None or base.mean == 0:
            return math.nan
        return best.mean / base.mean

    @property
    def values(self) -> tuple[OfflineValue, ...]:
        """Every value of the cell, the target-only baseline included."""
        baseline = self.target_only.values if self.target_only else ()
        own = tuple(v for p in self.points for v in p.values)
        return own + tuple(v for v in baseline if v not in own)


def _label(group: Sequence[PolicyResult]) -> str:
    return "natural" if any(p.alpha_label == "natural" for p in group) else group[0].alpha_label


def _point(
    group: Sequence[PolicyResult],
    values: dict[str, OfflineValue],
    still: dict[str, OfflineValue],
) -> OfflinePoint:
    return OfflinePoint(
        alpha=round(group[0].alpha, 12),
        alpha_label=_label(group),
        natural=any(is_natural(p) for p in group),
        values=tuple(values[p.policy_id] for p in group),
        stand_still=tuple(still[p.policy_id] for p in group if p.policy_id in still),
    )


def offline_cells(
    policies: Iterable[PolicyResult],
    metric: str,
    where: Callable[[PolicyResult], bool] | None = None,
) -> list[OfflineCell]:
    """Group policies with the metric into cells, one point per α, seeds averaged.

    A policy evaluated more than once (in sim and in the real world) counts once; policies
    whose evaluation has no finished trial count too, since the metric comes from training.

    For the action MSE each point also carries its policies' stand-still baseline.

    Args:
        policies: The evaluated policies.
        metric: ``"action_mse"`` or ``"test_loss"``.
        where: Optional filter applied first.

    Returns:
        The cells with |D_T| > 0 and |D_S| > 0, ordered by configuration, |D_T|, |D_S|.
    """
    unique: dict[str, PolicyResult] = {}
    for policy in policies:
        if where is None or where(policy):
            unique.setdefault(policy.policy_id, policy)
    values = {
        pid: value
        for pid, policy in unique.items()
        if (value := last_checkpoint_value(policy, metric)) is not None
    }
    # the stand-still baseline belongs beside the action MSE only (the test loss is in other units)
    still = {
        pid: value
        for pid, policy in unique.items()
        if metric == "action_mse"
        and (value := last_checkpoint_value(policy, STAND_STILL_METRIC)) is not None
    }
    chosen = [p for pid, p in unique.items() if pid in values]
    target_only: dict[tuple, list[PolicyResult]] = defaultdict(list)
    by_cell: dict[tuple, dict[float, list[PolicyResult]]] = defaultdict(lambda: defaultdict(list))
    for policy in chosen:
        key = config_key(policy)
        if policy.is_target_only and policy.target_demos:
            target_only[(key, policy.target_demos)].append(policy)
        if policy.target_demos and policy.sim_demos:
            cell = (key, policy.target_demos, policy.sim_demos)
            by_cell[cell][round(policy.alpha, 12)].append(policy)

    def baseline(key: tuple, target: int, sim: int) -> OfflinePoint | None:
        for candidate in (key, plain_key(key)):
            matches = target_only.get((candidate, target), [])
            if matches:
                same_cell = [p for p in matches if p.sim_demos == sim]
                group = same_cell or matches
                return OfflinePoint(
                    1.0,
                    "1",
                    False,
                    tuple(values[p.policy_id] for p in group),
                    tuple(still[p.policy_id] for p in group if p.policy_id in still),
                )
        return None

    cells = []
    for (key, target, sim), groups in by_cell.items():
        first = next(iter(groups.values()))[0]
        cells.append(
            OfflineCell(
                config=config_label(first),
                target_demos=int(target),
                sim_demos=int(sim),
                metric=metric,
                points=tuple(_point(groups[a], values, still) for a in sorted(groups)),
                key=key,
                target_only=baseline(key, target, sim),
            )
        )
    return sorted(
        cells, key=lambda c: (c.config != "vanilla", c.config, c.target_demos, c.sim_demos)
    )
