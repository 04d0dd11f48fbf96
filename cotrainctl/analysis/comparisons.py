"""Comparisons between configurations: finetuning, distribution shifts, ablations, real vs sim.

Every comparison is made per (real, |D_T|, |D_S|) cell and takes the best α of each
configuration (pooled over seeds), as the paper does.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from cotrainctl.analysis.alpha import (
    AlphaCell,
    AlphaPoint,
    best_over_alpha,
    config_key,
    config_label,
    is_plain,
)
from cotrainctl.analysis.results import AlphaSearchResult, PolicyResult

SizeKey = tuple[bool, int | None, int | None]


def _size_key(policy: PolicyResult) -> SizeKey:
    return (policy.real, policy.target_demos, policy.sim_demos)


def best_by_size(
    policies: Iterable[PolicyResult], where: Callable[[PolicyResult], bool]
) -> dict[SizeKey, AlphaPoint]:
    """(real, |D_T|, |D_S|) → best-α point among the policies matching ``where``."""
    grouped: dict[SizeKey, list[PolicyResult]] = defaultdict(list)
    for policy in policies:
        if where(policy):
            grouped[_size_key(policy)].append(policy)
    best = {key: best_over_alpha(group) for key, group in grouped.items()}
    return {key: point for key, point in sorted(best.items(), key=_sort_key) if point is not None}


def _sort_key(item: tuple[SizeKey, object]) -> tuple:
    real, target, sim = item[0]
    return (real, target or 0, sim or 0)


@dataclass(frozen=True)
class Comparison:
    """Best-α success of several named configurations in each cell they share.

    Attributes:
        title: What is compared.
        arms: Names of the configurations, in display order.
        cells: (real, |D_T|, |D_S|) → arm name → best-α point (arms without data absent).
    """

    title: str
    arms: tuple[str, ...]
    cells: dict[SizeKey, dict[str, AlphaPoint]]

    @property
    def empty(self) -> bool:
        """True when no cell has two arms to compare."""
        return not self.cells


def compare_arms(
    policies: list[PolicyResult],
    title: str,
    arms: dict[str, Callable[[PolicyResult], bool]],
    alpha_filter: Callable[[PolicyResult], bool] | None = None,
) -> Comparison:
    """Best-α success per cell for each named arm (a filter over policies).

    Only cells where at least two arms have data are kept: a lone arm compares with nothing.
    """
    cells: dict[SizeKey, dict[str, AlphaPoint]] = defaultdict(dict)
    for name, where in arms.items():
        selected = [p for p in policies if where(p) and (alpha_filter is None or alpha_filter(p))]
        for key, point in best_by_size(selected, lambda p: True).items():
            cells[key][name] = point
    shared = {key: arms for key, arms in cells.items() if len(arms) >= 2}
    ordered = dict(sorted(shared.items(), key=lambda item: _sort_key((item[0], None))))
    return Comparison(title=title, arms=tuple(arms), cells=ordered)


def _plain_except(*fields: str) -> Callable[[PolicyResult], bool]:
    """Policies that are plain in every respect except the named fields."""

    def check(policy: PolicyResult) -> bool:
        return (
            ("strategy" in fields or policy.strategy == "vanilla")
            and ("finetune" in fields or policy.finetune is None)
            and ("cfg_weight" in fields or policy.cfg_weight is None)
            and ("loss_weight" in fields or policy.loss_weight is None)
            and ("sim_shifts" in fields or not policy.sim_shifts)
            and not policy.target_shifts
            and ("variant" in fields or not policy.variant)
        )

    return check


def finetune_comparison(policies: list[PolicyResult]) -> Comparison:
    """Cotrain vs sim-only pretrain + finetune vs cotrain + finetune, per cell."""
    finetuned = _plain_except("finetune")
    return compare_arms(
        policies,
        "Finetuning",
        {
            "cotrain": is_plain,
            "sim-only → finetune": lambda p: finetuned(p) and p.finetune == "sim_only",
            "cotrain → finetune": lambda p: finetuned(p) and p.finetune == "cotrain",
        },
        alpha_filter=lambda p: p.finetune is not None or 0.0 < p.alpha < 1.0,
    )


def onehot_comparison(policies: list[PolicyResult]) -> Comparison:
    """Vanilla vs one-hot domain conditioning, per cell."""
    strategy_only = _plain_except("strategy")
    return compare_arms(
        policies,
        "One-hot vs vanilla",
        {
            "vanilla": is_plain,
            "one-hot": lambda p: strategy_only(p) and p.strategy == "one_hot",
        },
    )


def loss_comparison(policies: list[PolicyResult]) -> Comparison:
    """Vanilla vs MMD vs adversarial (best over α and λ), per cell."""
    weighted = _plain_except("strategy", "loss_weight")
    return compare_arms(
        policies,
        "Vanilla vs MMD vs adversarial",
        {
            "vanilla": is_plain,
            "MMD": lambda p: weighted(p) and p.strategy == "mmd",
            "adversarial": lambda p: weighted(p) and p.strategy == "adversarial",
        },
    )


@dataclass(frozen=True)
class SweepCurve:
    """Best-α success vs a swept setting (CFG w, λ, shift level) in one cell.

    Attributes:
        name: The series' name (strategy, shift).
        cell: (real, |D_T|, |D_S|).
        levels: The setting's values, in display order.
        points: Best-α point per level.
        baseline: Best-α point of the plain configuration in the same cell, if any.
    """

    name: str
    cell: SizeKey
    levels: tuple[object, ...]
    points: tuple[AlphaPoint, ...]
    baseline: AlphaPoint | None


def _level_order(level: object) -> tuple:
    """Numeric levels by size of the shift (0, 3, −3, −6); others keep their first-seen order."""
    try:
        value = float(level)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return (1, 0.0, 0.0)
    return (0, abs(value), -value)


def sweep_curves(
    policies: list[PolicyResult],
    name_of: Callable[[PolicyResult], str | None],
    level_of: Callable[[PolicyResult], object],
) -> list[SweepCurve]:
    """Group policies by (series name, cell) and take the best α at every level.

    Args:
        policies: Evaluated policies.
        name_of: The series a policy belongs to, None to leave it out.
        level_of: The swept setting's value for a policy.

    Returns:
        Curves ordered by name and cell, each with the plain baseline of its cell.
    """
    grouped: dict[tuple[str, SizeKey], dict[object, list[PolicyResult]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for policy in policies:
        name = name_of(policy)
        if name is not None:
            grouped[(name, _size_key(policy))][level_of(policy)].append(policy)
    baselines = best_by_size(policies, is_plain)
    curves = []
    for (name, cell), by_level in sorted(
        grouped.items(), key=lambda i: (i[0][0], _sort_key((i[0][1], None)))
    ):
        levels = sorted(by_level, key=_level_order)
        points = tuple(best_over_alpha(by_level[level]) for level in levels)
        kept = [(lv, pt) for lv, pt in zip(levels, points, strict=True) if pt is not None]
        if not kept:
            continue
        curves.append(
            SweepCurve(
                name=name,
                cell=cell,
                levels=tuple(lv for lv, _ in kept),
                points=tuple(pt for _, pt in kept),
                baseline=baselines.get(cell),
            )
        )
    return curves


def cfg_curves(policies: list[PolicyResult]) -> list[SweepCurve]:
    """CFG success vs guidance weight w per cell."""
    cfg = _plain_except("strategy", "cfg_weight")
    return sweep_curves(
        policies,
        lambda p: "cfg" if cfg(p) and p.strategy == "cfg" else None,
        lambda p: p.cfg_weight if p.cfg_weight is not None else 0.0,
    )


def loss_weight_curves(policies: list[PolicyResult]) -> list[SweepCurve]:
    """MMD / adversarial success vs λ per cell."""
    weighted = _plain_except("strategy", "loss_weight")
    return sweep_curves(
        policies,
        lambda p: p.strategy if weighted(p) and p.strategy in ("mmd", "adversarial") else None,
        lambda p: p.loss_weight if p.loss_weight is not None else 0.0,
    )


def shift_curves(policies: list[PolicyResult]) -> list[SweepCurve]:
    """Best-mixture success per shift and level (one shift at a time), and per variant.

    A policy with exactly one sim shift belongs to that shift's series; policies with a
    ``variant`` (e.g. ``no_visual_gap``) form the ``variants`` series, keyed by the variant.
    """
    shifted = _plain_except("sim_shifts")
    variant = _plain_except("variant")

    def name_of(policy: PolicyResult) -> str | None:
        if shifted(policy) and len(policy.sim_shifts) == 1:
            return next(iter(policy.sim_shifts))
        if variant(policy) and policy.variant:
            return "variants"
        return None

    def level_of(policy: PolicyResult) -> object:
        if policy.variant:
            return policy.variant
        return next(iter(policy.sim_shifts.values()))

    return sweep_curves(policies, name_of, level_of)


@dataclass(frozen=True)
class RealSimPair:
    """The same configuration, cell and α evaluated in simulation and in the real world."""

    label: str
    target_demos: int | None
    sim_demos: int | None
    alpha_label: str
    sim: AlphaPoint
    real: AlphaPoint


def real_vs_sim_pairs(policies: list[PolicyResult]) -> list[RealSimPair]:
    """Pairs of sim and real evaluations that share configuration, sizes and α."""
    grouped: dict[tuple, dict[bool, list[PolicyResult]]] = defaultdict(lambda: defaultdict(list))
    for policy in policies:
        key = (config_key(policy), policy.target_demos, policy.sim_demos, round(policy.alpha, 12))
        grouped[key][policy.real].append(policy)
    pairs = []
    for key, sides in grouped.items():
        if True in sides and False in sides:
            sim_point, real_point = best_over_alpha(sides[False]), best_over_alpha(sides[True])
            if sim_point is None or real_point is None:
                continue
            pairs.append(
                RealSimPair(
                    label=config_label(sides[False][0]),
                    target_demos=key[1],
                    sim_demos=key[2],
                    alpha_label=sim_point.alpha_label,
                    sim=sim_point,
                    real=real_point,
                )
            )
    return sorted(
        pairs, key=lambda p: (p.label, p.target_demos or 0, p.sim_demos or 0, p.sim.alpha)
    )


@dataclass(frozen=True)
class SearchComparison:
    """An Optuna α search next to the grid optimum of the same cell."""

    search: AlphaSearchResult
    grid: AlphaCell | None

    @property
    def alpha_gap(self) -> float | None:
        """|searched best α − grid best α|, None where either is missing."""
        best = self.search.best
        if best is None or self.grid is None:
            return None
        return abs(best.alpha - self.grid.best.alpha)

    @property
    def success_gap(self) -> float | None:
        """Searched best objective − grid best success, None where either is missing."""
        best = self.search.best
        if best is None or self.grid is None:
            return None
        return best.objective - self.grid.best.success


def search_comparisons(
    searches: Iterable[AlphaSearchResult], cells: Iterable[AlphaCell]
) -> list[SearchComparison]:
    """Match each α search to the plain simulated grid cell with the same sizes."""
    grid = {
        (c.target_demos, c.sim_demos): c
        for c in cells
        if c.config == "vanilla" and not c.real and len(c.points) >= 2
    }
    return [
        SearchComparison(search=s, grid=grid.get((s.target_demos, s.sim_demos)))
        for s in sorted(searches, key=lambda s: (s.target_demos, s.sim_demos))
    ]
