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
    points_by_alpha,
)
from cotrainctl.analysis.results import AlphaSearchResult, PolicyResult
from cotrainctl.sim.scenario import VISUAL_SHIFTS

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
    """Cotrain vs sim-only pretrain + finetune vs cotrain + finetune, per cell.

    Each arm makes one choice of α, as the paper does: cotraining takes its best α; the
    cotrain + finetune arm is the finetuned policy *of that α* (selected on the cotrained
    evaluations, never again on the finetuned ones, which would give this arm a second pick);
    where that α was not finetuned and the cell finetuned a single α (a recipe's
    ``finetune.cotrain_alpha``), that one. Sim-only pretraining has α = 0.
    """
    finetuned = _plain_except("finetune")
    cotrained = best_by_size(policies, lambda p: is_plain(p) and 0.0 < p.alpha < 1.0)
    sim_only = best_by_size(policies, lambda p: finetuned(p) and p.finetune == "sim_only")
    grouped: dict[SizeKey, list[PolicyResult]] = defaultdict(list)
    for policy in policies:
        if finetuned(policy) and policy.finetune == "cotrain" and policy.n_trials:
            grouped[_size_key(policy)].append(policy)
    arms = ("cotrain", "sim-only → finetune", "cotrain → finetune")
    cells: dict[SizeKey, dict[str, AlphaPoint]] = defaultdict(dict)
    for key, point in cotrained.items():
        cells[key]["cotrain"] = point
    for key, point in sim_only.items():
        cells[key]["sim-only → finetune"] = point
    for key, group in grouped.items():
        alphas = {round(p.alpha, 12) for p in group}
        best = cotrained.get(key)
        if best is not None and round(best.alpha, 12) in alphas:
            chosen = [p for p in group if round(p.alpha, 12) == round(best.alpha, 12)]
        elif len(alphas) == 1:
            chosen = group
        else:
            continue  # several finetuned α and no cotrained choice among them: no fair pick
        finetuned_best = best_over_alpha(chosen)
        if finetuned_best is not None:
            cells[key]["cotrain → finetune"] = finetuned_best
    shared = {key: found for key, found in cells.items() if len(found) >= 2}
    ordered = dict(sorted(shared.items(), key=lambda item: _sort_key((item[0], None))))
    return Comparison(title="Finetuning", arms=arms, cells=ordered)


#: sim data with one whole gap removed, as the one-hot study names its settings
_GAP_REMOVALS: dict[str, dict[str, object]] = {
    "no visual gap": {"visual": "target"},
    "no physics gap": {"physics": "target"},
    "no gap": {"visual": "target", "physics": "target"},
}


def onehot_comparison(policies: list[PolicyResult]) -> Comparison:
    """Vanilla vs one-hot domain conditioning, per cell, and per sim setting where the sweep
    also removed the visual or the physics gap (arms ``vanilla, no visual gap`` …)."""
    base = _plain_except("strategy", "sim_shifts", "variant")

    def arm(strategy: str, shifts: dict[str, object]) -> Callable[[PolicyResult], bool]:
        return lambda p: base(p) and p.strategy == strategy and p.sim_shifts == shifts

    arms = {"vanilla": arm("vanilla", {}), "one-hot": arm("one_hot", {})}
    for setting, shifts in _GAP_REMOVALS.items():
        if any(base(p) and p.strategy == "one_hot" and p.sim_shifts == shifts
               for p in policies):
            arms[f"vanilla, {setting}"] = arm("vanilla", shifts)
            arms[f"one-hot, {setting}"] = arm("one_hot", shifts)
    return compare_arms(policies, "One-hot vs vanilla", arms)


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
        alphas: Every α's point per level (the best of each is in ``points``).
    """

    name: str
    cell: SizeKey
    levels: tuple[object, ...]
    points: tuple[AlphaPoint, ...]
    baseline: AlphaPoint | None
    alphas: tuple[tuple[AlphaPoint, ...], ...] = ()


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

    def members(policy: PolicyResult) -> list[tuple[str, object]]:
        name = name_of(policy)
        return [] if name is None else [(name, level_of(policy))]

    return _curves(policies, members, best_by_size(policies, is_plain))


def _curves(
    policies: list[PolicyResult],
    members: Callable[[PolicyResult], list[tuple[str, object]]],
    baselines: dict[SizeKey, AlphaPoint],
) -> list[SweepCurve]:
    """Curves from each policy's (series, level) memberships; one policy may be in several."""
    grouped: dict[tuple[str, SizeKey], dict[object, list[PolicyResult]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for policy in policies:
        for name, level in members(policy):
            grouped[(name, _size_key(policy))][level].append(policy)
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
                alphas=tuple(points_by_alpha(by_level[lv]) for lv, _ in kept),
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


#: level 1 of every graded shift: the paper's default sim, which every row of its shift study
#: shares (``recipes/paper/distribution_shifts.yaml``); a missing shift is at its neutral value
LEVEL_ONE: dict[str, object] = {
    "color_mean": 0.0,
    "color_randomization": 0.025,
    "camera_yaw": 0.0,
    "com_y_offset": 0.0,
    "goal_y_offset": 0.0,
    "object": "T",
}
_VARIANTS = {"visual": "no_visual_gap", "physics": "no_physics_gap"}


def _neutral(name: str) -> object:
    return "T" if name == "object" else 0.0


def _same_level(a: object, b: object) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(float(a) - float(b)) < 1e-9
    return a == b


def level_one_deviations(sim_shifts: dict[str, object]) -> dict[str, object]:
    """The shifts in which a sim dataset differs from level 1 of every shift (:data:`LEVEL_ONE`).

    A ``visual`` section swap replaces the visual shifts, so those do not count beside it.
    """
    deviations = {
        name: sim_shifts.get(name, _neutral(name))
        for name, level in LEVEL_ONE.items()
        if not _same_level(sim_shifts.get(name, _neutral(name)), level)
    }
    deviations.update({k: v for k, v in sim_shifts.items() if k not in LEVEL_ONE})
    if "visual" in deviations:
        # the swap replaces the visual section, the visual field shifts with it
        deviations = {k: v for k, v in deviations.items()
                      if k == "visual" or k not in VISUAL_SHIFTS}
    return deviations


def shift_curves(policies: list[PolicyResult]) -> list[SweepCurve]:
    """Best-mixture success per shift and level (one shift at a time), and per variant.

    Two designs are read. When some shifted policies are at level 1 of every shift (the
    paper's design: every row shares that baseline and varies one shift), a policy belongs to
    the series of the one shift in which it differs from level 1, the level-1 policies belong
    to every series (at each series' level 1) and are each curve's baseline, and the gap
    removals form the ``variants`` series. Otherwise (one shift on top of the unshifted sim) a
    policy with exactly one sim shift belongs to that shift's series, the plain unshifted
    policies are the baseline, and policies with a ``variant`` (e.g. ``no_visual_gap``) form the
    ``variants`` series, keyed by the variant.
    """
    shifted = _plain_except("sim_shifts", "variant")
    candidates = [p for p in policies if shifted(p) and p.sim_shifts]
    level_one = [p for p in candidates if not level_one_deviations(p.sim_shifts)]
    if level_one:
        return _level_one_curves(candidates, level_one)
    single = _plain_except("sim_shifts")
    variant = _plain_except("variant")

    def name_of(policy: PolicyResult) -> str | None:
        if single(policy) and len(policy.sim_shifts) == 1:
            return next(iter(policy.sim_shifts))
        if variant(policy) and policy.variant:
            return "variants"
        return None

    def level_of(policy: PolicyResult) -> object:
        if policy.variant:
            return policy.variant
        return next(iter(policy.sim_shifts.values()))

    return sweep_curves(policies, name_of, level_of)


def _level_one_curves(
    candidates: list[PolicyResult], level_one: list[PolicyResult]
) -> list[SweepCurve]:
    """Shift curves of the paper's design: one shift varied at a time from level 1."""
    series: dict[SizeKey, set[str]] = defaultdict(set)
    memberships: dict[str, list[tuple[str, object]]] = {}
    for policy in candidates:
        deviations = level_one_deviations(policy.sim_shifts)
        if len(deviations) != 1:
            continue
        (name, level), = deviations.items()
        if name in _VARIANTS:
            name, level = "variants", policy.variant or _VARIANTS[name]
        memberships[policy.policy_id + policy.eval_id] = [(name, level)]
        series[_size_key(policy)].add(name)

    def members(policy: PolicyResult) -> list[tuple[str, object]]:
        if not level_one_deviations(policy.sim_shifts):
            return [(name, LEVEL_ONE.get(name, "level 1"))
                    for name in sorted(series[_size_key(policy)])]
        return memberships.get(policy.policy_id + policy.eval_id, [])

    return _curves(candidates, members, best_by_size(level_one, lambda p: True))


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
