"""Best α per (|D_T|, |D_S|) cell: pooled success rates per α, markers and baselines."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from cotrainctl.analysis.results import PolicyResult
from cotrainctl.analysis.stats import Difference, rate_difference, standard_error

#: Cell settings that make two policies different experiments (besides sizes, α and seed).
CONFIG_FIELDS = (
    "policy_class",
    "strategy",
    "finetune",
    "cfg_weight",
    "loss_weight",
    "sim_shifts",
    "target_shifts",
    "variant",
)
NATURAL_TOLERANCE = 1e-9
#: Verdicts of a cell's ranking (:attr:`AlphaCell.verdict`).
VERDICT_BEST = "best"
VERDICT_TIE = "tie"
VERDICT_NO_SIGNAL = "no signal"


def _freeze(value: object) -> object:
    if isinstance(value, dict):
        return tuple(sorted((str(k), _freeze(v)) for k, v in value.items()))
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    return value


def config_key(policy: PolicyResult, exclude: Sequence[str] = ()) -> tuple:
    """A hashable key of the policy's configuration (fields of :data:`CONFIG_FIELDS`)."""
    values = {
        "policy_class": policy.policy_class,
        "strategy": policy.strategy,
        "finetune": policy.finetune,
        "cfg_weight": policy.cfg_weight,
        "loss_weight": policy.loss_weight,
        "sim_shifts": _freeze(policy.sim_shifts),
        "target_shifts": _freeze(policy.target_shifts),
        "variant": policy.variant,
    }
    return tuple((name, values[name]) for name in CONFIG_FIELDS if name not in exclude)


def config_label(policy: PolicyResult, exclude: Sequence[str] = ()) -> str:
    """A short readable name of the configuration, e.g. ``"cfg w=0.5"`` or ``"vanilla"``."""
    parts: list[str] = []
    if "policy_class" not in exclude and policy.policy_class != "diffusion":
        parts.append(policy.policy_class)
    if "strategy" not in exclude:
        parts.append(policy.strategy)
    if "cfg_weight" not in exclude and policy.cfg_weight is not None:
        parts.append(f"w={policy.cfg_weight:g}")
    if "loss_weight" not in exclude and policy.loss_weight is not None:
        parts.append(f"λ={policy.loss_weight:g}")
    if "finetune" not in exclude and policy.finetune is not None:
        parts.append(f"finetune:{policy.finetune}")
    if "sim_shifts" not in exclude:
        parts.extend(f"sim {name}={level}" for name, level in sorted(policy.sim_shifts.items()))
    if "target_shifts" not in exclude:
        parts.extend(
            f"target {name}={level}" for name, level in sorted(policy.target_shifts.items())
        )
    if "variant" not in exclude and policy.variant:
        parts.append(policy.variant)
    return " ".join(parts) or "—"


def is_plain(policy: PolicyResult) -> bool:
    """Vanilla cotraining without finetuning, shifts, variants or strategy weights."""
    return (
        policy.strategy == "vanilla"
        and policy.finetune is None
        and policy.cfg_weight is None
        and policy.loss_weight is None
        and not policy.sim_shifts
        and not policy.target_shifts
        and not policy.variant
    )


def is_primary(policy: PolicyResult) -> bool:
    """A configuration the best-α table covers: any strategy, but no finetuning, shifts,
    variants or strategy weights (those have their own comparisons)."""
    return (
        policy.finetune is None
        and policy.cfg_weight is None
        and policy.loss_weight is None
        and not policy.sim_shifts
        and not policy.target_shifts
        and not policy.variant
    )


def is_natural(policy: PolicyResult) -> bool:
    """True when the policy was trained at the natural mixing ratio |D_T|/(|D_T|+|D_S|)."""
    if policy.alpha_label == "natural":
        return True
    natural = policy.natural_alpha
    return natural is not None and abs(policy.alpha - natural) <= NATURAL_TOLERANCE


@dataclass(frozen=True)
class Pooled:
    """Trials of one or more evaluations pooled together (e.g. over training seeds).

    Attributes:
        n_success: Successes over the pooled evaluations.
        n_trials: Trials over the pooled evaluations.
        policy_ids: The policies pooled.
    """

    n_success: int
    n_trials: int
    policy_ids: tuple[str, ...]

    @property
    def success(self) -> float:
        return self.n_success / self.n_trials if self.n_trials else math.nan

    @property
    def se(self) -> float:
        return standard_error(self.n_success, self.n_trials)

    @property
    def n_seeds(self) -> int:
        """Training runs (seeds) behind the pooled trials: the distinct policies pooled."""
        return len(self.policy_ids)


def pool(policies: Iterable[PolicyResult]) -> Pooled:
    """Pool the trials of distinct evaluations (an eval listed twice counts once)."""
    seen: dict[str, PolicyResult] = {}
    for policy in policies:
        seen.setdefault(policy.eval_id, policy)
    chosen = list(seen.values())
    return Pooled(
        n_success=sum(p.n_success for p in chosen),
        n_trials=sum(p.n_trials for p in chosen),
        policy_ids=tuple(dict.fromkeys(p.policy_id for p in chosen)),
    )


@dataclass(frozen=True)
class AlphaPoint:
    """Pooled success of the policies of one cell at one α."""

    alpha: float
    alpha_label: str
    natural: bool
    pooled: Pooled

    @property
    def success(self) -> float:
        return self.pooled.success

    @property
    def se(self) -> float:
        return self.pooled.se


@dataclass(frozen=True)
class AlphaCell:
    """Every α tried for one (configuration, real/sim, |D_T|, |D_S|) cell.

    Attributes:
        config: Readable configuration label.
        real: True for real-world evaluations.
        target_demos: |D_T|.
        sim_demos: |D_S|.
        points: One per α, ordered by α.
        key: The configuration key (:func:`config_key`).
        target_only: The α = 1 baseline (from this cell or a target-only policy with the same
            |D_T| and configuration), None when there is none.
        sim_only: The α = 0 baseline, None when there is none.
    """

    config: str
    real: bool
    target_demos: int
    sim_demos: int
    points: tuple[AlphaPoint, ...]
    key: tuple
    target_only: Pooled | None
    sim_only: Pooled | None

    @property
    def best(self) -> AlphaPoint:
        """The α with the highest success (the smaller α on ties)."""
        return max(self.points, key=lambda p: (p.success, -p.alpha))

    @property
    def rankable(self) -> bool:
        """True when the α values of the cell differ in success, so that one of them is best.

        A cell where every α failed every trial, where every α reached the same success rate,
        or with a single α carries no signal to rank its mixing ratios.
        """
        return len({p.success for p in self.points if p.pooled.n_trials}) > 1

    @property
    def runner_up(self) -> AlphaPoint | None:
        """The second-highest success of the cell (None with fewer than two α evaluated)."""
        ordered = sorted(
            (p for p in self.points if p.pooled.n_trials), key=lambda p: (-p.success, p.alpha)
        )
        return ordered[1] if len(ordered) > 1 else None

    @property
    def margin(self) -> Difference | None:
        """Best − runner-up success and its SE (:func:`~cotrainctl.analysis.stats.rate_difference`)."""
        runner_up = self.runner_up
        if runner_up is None:
            return None
        best = self.best.pooled
        return rate_difference(
            best.n_success, best.n_trials, runner_up.pooled.n_success, runner_up.pooled.n_trials
        )

    @property
    def verdict(self) -> str:
        """How the cell ranks its α values.

        :data:`VERDICT_NO_SIGNAL` when the α values do not differ (not :attr:`rankable`),
        :data:`VERDICT_TIE` when the best α beats the runner-up by no more than
        ``SEPARATION_FACTOR`` (2) standard errors of the difference, else :data:`VERDICT_BEST`.
        """
        if not self.rankable:
            return VERDICT_NO_SIGNAL
        margin = self.margin
        return VERDICT_BEST if margin is not None and margin.positive else VERDICT_TIE

    @property
    def ranked_best(self) -> AlphaPoint | None:
        """:attr:`best` when it beats the runner-up beyond 2 SE, else None (nothing to mark ★)."""
        return self.best if self.verdict == VERDICT_BEST else None

    @property
    def best_cotrained(self) -> AlphaPoint | None:
        """The best α strictly between 0 and 1, None when the cell has none."""
        inner = [p for p in self.points if 0.0 < p.alpha < 1.0]
        return max(inner, key=lambda p: (p.success, -p.alpha)) if inner else None

    @property
    def natural(self) -> AlphaPoint | None:
        return next((p for p in self.points if p.natural), None)

    @property
    def improvement(self) -> float:
        """Best cotrained success / target-only success (inf when target-only is 0, NaN if unknown)."""
        best = self.best_cotrained
        if best is None or self.target_only is None or not self.target_only.n_trials:
            return math.nan
        base = self.target_only.success
        if base == 0:
            return math.inf if best.success > 0 else math.nan
        return best.success / base


def _cell_key(policy: PolicyResult) -> tuple:
    return (config_key(policy), policy.real, policy.target_demos, policy.sim_demos)


def alpha_cells(
    policies: Iterable[PolicyResult],
    where: Callable[[PolicyResult], bool] | None = None,
) -> list[AlphaCell]:
    """Group policies into (configuration, real, |D_T|, |D_S|) cells with pooled success per α.

    Only cells with both |D_T| > 0 and |D_S| > 0 and some policy with α < 1 are returned (a
    lone target-only arm only extends the target-only curve), and only evaluations with
    finished trials count. Seeds are pooled: the success rate of an α is the total of
    successes over the total of trials of its evaluations.

    Args:
        policies: The evaluated policies.
        where: Optional filter applied first.

    Returns:
        The cells, ordered by configuration, real, |D_T|, |D_S|.
    """
    chosen = [p for p in policies if p.n_trials > 0 and (where is None or where(p))]
    baselines = Baselines(chosen)
    by_cell: dict[tuple, list[PolicyResult]] = defaultdict(list)
    for policy in chosen:
        if policy.target_demos and policy.sim_demos:
            by_cell[_cell_key(policy)].append(policy)
    # a (|D_T|, |D_S|) with target-only policies alone is a baseline arm (extra |D_T| of the
    # target-only curve), not a cell with a mixture to choose
    cells = [_build_cell(members, baselines) for members in by_cell.values()
             if not all(p.is_target_only for p in members)]
    return sorted(
        cells, key=lambda c: (c.config != "vanilla", c.config, c.real, c.target_demos, c.sim_demos)
    )


def _build_cell(members: list[PolicyResult], baselines: Baselines) -> AlphaCell:
    first = members[0]
    by_alpha: dict[float, list[PolicyResult]] = defaultdict(list)
    for policy in members:
        by_alpha[round(policy.alpha, 12)].append(policy)
    points = tuple(
        AlphaPoint(
            alpha=alpha,
            alpha_label=_label_of(group),
            natural=any(is_natural(p) for p in group),
            pooled=pool(group),
        )
        for alpha, group in sorted(by_alpha.items())
    )
    return AlphaCell(
        config=config_label(first),
        real=first.real,
        target_demos=int(first.target_demos or 0),
        sim_demos=int(first.sim_demos or 0),
        points=points,
        key=config_key(first),
        target_only=baselines.target_only(first),
        sim_only=baselines.sim_only(first),
    )


def plain_key(key: tuple) -> tuple:
    """The plain vanilla configuration of the policy class of ``key`` (baselines stand in
    across strategies, never across policy classes)."""
    policy_class = dict(key).get("policy_class", "diffusion")
    return tuple((name, policy_class if name == "policy_class" else value)
                 for name, value in PLAIN_CONFIG_KEY)


def _label_of(group: list[PolicyResult]) -> str:
    return "natural" if any(p.alpha_label == "natural" for p in group) else group[0].alpha_label


#: The configuration key of plain vanilla cotraining (of the default policy class).
PLAIN_CONFIG_KEY: tuple = (
    ("policy_class", "diffusion"),
    ("strategy", "vanilla"),
    ("finetune", None),
    ("cfg_weight", None),
    ("loss_weight", None),
    ("sim_shifts", ()),
    ("target_shifts", ()),
    ("variant", None),
)


class Baselines:
    """Target-only (α = 1) and sim-only (α = 0) policies indexed by configuration and size.

    Policies of a cell's own configuration are preferred; without them the plain vanilla ones
    stand in (with one dataset only, domain conditioning has nothing to tell apart). Within a
    configuration, a baseline from the same cell is preferred over one from another cell.
    """

    def __init__(self, policies: Iterable[PolicyResult]) -> None:
        self._target: dict[tuple, list[PolicyResult]] = defaultdict(list)
        self._sim: dict[tuple, list[PolicyResult]] = defaultdict(list)
        for policy in policies:
            if not policy.n_trials:
                continue
            key = config_key(policy)
            if policy.is_target_only and policy.target_demos:
                self._target[(key, policy.real, policy.target_demos)].append(policy)
            if policy.is_sim_only and policy.sim_demos:
                self._sim[(key, policy.real, policy.sim_demos)].append(policy)

    def target_only(self, policy: PolicyResult) -> Pooled | None:
        """Pooled target-only policies with the same |D_T| as ``policy``."""
        return self._find(self._target, policy, policy.target_demos, same=lambda p: p.sim_demos)

    def sim_only(self, policy: PolicyResult) -> Pooled | None:
        """Pooled sim-only policies with the same |D_S| as ``policy``."""
        return self._find(self._sim, policy, policy.sim_demos, same=lambda p: p.target_demos)

    def target_only_curve(self, key: tuple, real: bool) -> dict[int, Pooled]:
        """|D_T| → pooled target-only success for one configuration (else plain vanilla)."""
        for candidate in (key, plain_key(key)):
            curve = {
                int(size): pool(group)
                for (k, r, size), group in self._target.items()
                if k == candidate and r == real
            }
            if curve:
                return dict(sorted(curve.items()))
        return {}

    def _find(
        self,
        index: dict[tuple, list[PolicyResult]],
        policy: PolicyResult,
        size: int | None,
        same: Callable[[PolicyResult], int | None],
    ) -> Pooled | None:
        own = config_key(policy)
        for key in (own, plain_key(own)):
            matches = index.get((key, policy.real, size), [])
            if matches:
                same_cell = [p for p in matches if same(p) == same(policy)]
                return pool(same_cell or matches)
        return None


def points_by_alpha(policies: Iterable[PolicyResult]) -> tuple[AlphaPoint, ...]:
    """One pooled point per α among the given policies (evaluated ones only), ordered by α."""
    by_alpha: dict[float, list[PolicyResult]] = defaultdict(list)
    for policy in policies:
        if policy.n_trials:
            by_alpha[round(policy.alpha, 12)].append(policy)
    return tuple(
        AlphaPoint(alpha, _label_of(group), any(is_natural(p) for p in group), pool(group))
        for alpha, group in sorted(by_alpha.items())
    )


def best_over_alpha(policies: Iterable[PolicyResult]) -> AlphaPoint | None:
    """The best α among the given policies (pooled per α), None without policies."""
    points = points_by_alpha(policies)
    return max(points, key=lambda p: (p.success, -p.alpha)) if points else None
