"""The paper's claims about configurations: the real world, finetuning, distribution shifts,
the visual and physics gaps, the domain code, CFG and the alternative losses.

Each claim (keys g–r, after the scaling claims a–f of :mod:`cotrainctl.analysis.claims`) is
made of comparisons of best-α success rates per cell, read by the claim rule of
:mod:`cotrainctl.analysis.verdicts`, and names the shipped recipe that decides it at the
paper's scale. A sweep without the cells a claim compares gets "not testable in this sweep:
needs …". Pure functions on the results; no plotting.
"""

from __future__ import annotations

from collections.abc import Sequence

from cotrainctl.analysis.alpha import AlphaPoint, alpha_cells, is_plain
from cotrainctl.analysis.comparisons import (
    LEVEL_ONE,
    SizeKey,
    SweepCurve,
    cfg_curves,
    finetune_comparison,
    loss_comparison,
    onehot_comparison,
    shift_curves,
)
from cotrainctl.analysis.results import PolicyResult
from cotrainctl.analysis.verdicts import (
    FAILS,
    HOLDS,
    UNDECIDED,
    Claim,
    Evidence,
    decided,
    not_testable,
    rate_comparison,
)

REAL_RECIPE = "recipes/paper/real_world_cotraining.yaml"
FINETUNE_RECIPE = "recipes/paper/finetuning.yaml"
SHIFTS_RECIPE = "recipes/paper/distribution_shifts.yaml"
ONE_HOT_RECIPE = "recipes/paper/one_hot.yaml"
CFG_RECIPE = "recipes/paper/cfg.yaml"
LOSSES_RECIPE = "recipes/paper/alternative_losses.yaml"

STATEMENTS = {
    "g": "in the real world, sim-and-real cotraining beats real-only (paper: 2–7× at small "
         "|D_R|)",
    "h": "mixing the data beats sim-only pretraining followed by finetuning",
    "i": "finetuning a cotrained policy does not consistently improve it",
    "j": "physics (CoM) and task (goal, object) shifts in the sim data lower success",
    "k": "success is least sensitive to the colour-mean shift",
    "l": "the best α rises with colour randomization and with the goal shift",
    "m": "removing the physics gap raises success (paper: +15.5 points over level 1)",
    "n": "with a physics gap, removing the visual gap lowers success and a one-hot domain "
         "code recovers it",
    "o": "without a physics gap, removing the visual gap raises success",
    "p": "a one-hot domain code (CFG with w = 0) improves on vanilla cotraining",
    "q": "classifier-free guidance with w > 0 does not improve on vanilla cotraining",
    "r": "the MMD and adversarial losses do not reliably outperform vanilla cotraining",
}
PHYSICS_AND_TASK_SHIFTS = ("com_y_offset", "goal_y_offset", "object")
ALPHA_SHIFTS = ("color_randomization", "goal_y_offset")


def _scope(cell: SizeKey) -> str:
    real, target, sim = cell
    return ("real, " if real else "") + f"|D_T|={target}, |D_S|={sim}"


def _claim(key: str, evidence: list[Evidence], recipe: str, needs: str) -> Claim:
    if not evidence:
        return not_testable(key, STATEMENTS[key], needs, recipe)
    return decided(key, STATEMENTS[key], evidence, recipe)


def _compare(scope: str, first: tuple[str, AlphaPoint], second: tuple[str, AlphaPoint],
             no_gain: bool = False) -> Evidence:
    (first_name, first_point), (second_name, second_point) = first, second
    return rate_comparison(
        scope, f"{first_name} (α={first_point.alpha_label})", first_point.pooled,
        f"{second_name} (α={second_point.alpha_label})", second_point.pooled, no_gain=no_gain,
    )


def _arm_pairs(cells: dict[SizeKey, dict[str, AlphaPoint]], first: str, second: str,
               prefix: str = "", no_gain: bool = False) -> list[Evidence]:
    """``first`` vs ``second`` in every cell of a :class:`Comparison` that has both arms."""
    return [
        _compare(prefix + _scope(key), (first, arms[first]), (second, arms[second]), no_gain)
        for key, arms in cells.items() if first in arms and second in arms
    ]


# -- g. the real world ---------------------------------------------------------------------------
def real_world_cotraining(policies: Sequence[PolicyResult]) -> Claim:
    """Claim g: per real cell, the best cotrained α beats the real-only (α = 1) baseline."""
    evidence = []
    for cell in alpha_cells(policies, where=lambda p: is_plain(p) and p.real):
        best, base = cell.best_cotrained, cell.target_only
        if best is None or base is None or not base.n_trials:
            continue
        ratio = cell.improvement
        found = rate_comparison(
            f"real, |D_R|={cell.target_demos}, |D_S|={cell.sim_demos}",
            f"best cotrained α={best.alpha_label}", best.pooled, "real-only", base,
        )
        ratio_text = "" if ratio != ratio else f"; {ratio:.1f}× the real-only rate"
        evidence.append(Evidence(found.scope, found.verdict, found.text + ratio_text,
                                 found.estimate, found.se, found.needed, found.needed_count))
    return _claim("g", evidence, REAL_RECIPE,
                  "operator-judged real-world evaluations of cotrained and real-only policies")


# -- h, i. finetuning ----------------------------------------------------------------------------
def mixing_beats_pretraining(policies: list[PolicyResult]) -> Claim:
    """Claim h: per cell, cotraining (best α) beats sim-only pretraining + finetuning."""
    evidence = _arm_pairs(finetune_comparison(policies).cells, "cotrain", "sim-only → finetune")
    return _claim("h", evidence, FINETUNE_RECIPE,
                  "cotrained and sim-only-pretrained-then-finetuned policies of the same cells")


def finetuning_cotrained_no_gain(policies: list[PolicyResult]) -> Claim:
    """Claim i: per cell, finetuning the cotrained policy gains nothing (no-gain rule)."""
    evidence = _arm_pairs(finetune_comparison(policies).cells, "cotrain → finetune", "cotrain",
                          no_gain=True)
    return _claim("i", evidence, FINETUNE_RECIPE,
                  "cotrained policies and the same policies finetuned on the target data")


# -- j, k, l, m. distribution shifts ---------------------------------------------------------------
def _is_level_one(name: str, level: object) -> bool:
    reference = LEVEL_ONE.get(name)
    if isinstance(level, int | float) and isinstance(reference, int | float):
        return abs(float(level) - float(reference)) < 1e-9
    return level == reference


def _level_one(curve: SweepCurve) -> AlphaPoint | None:
    """The curve's level-1 point (the shared baseline of the paper's design), else its
    baseline."""
    for level, point in zip(curve.levels, curve.points, strict=True):
        if _is_level_one(curve.name, level):
            return point
    return curve.baseline


def _strongest(curve: SweepCurve) -> tuple[object, AlphaPoint, tuple[AlphaPoint, ...]] | None:
    """The strongest level of a shift curve (the last, levels are ordered by size)."""
    for index in reversed(range(len(curve.levels))):
        level = curve.levels[index]
        if not _is_level_one(curve.name, level):
            alphas = curve.alphas[index] if curve.alphas else ()
            return level, curve.points[index], alphas
    return None


def _shift_curves(policies: list[PolicyResult]) -> list[SweepCurve]:
    return [c for c in shift_curves(policies) if c.name != "variants"]


def shifts_hurt(policies: list[PolicyResult]) -> Claim:
    """Claim j: level 1 beats the strongest level of each physics and task shift."""
    evidence = []
    for curve in _shift_curves(policies):
        strongest, base = _strongest(curve), _level_one(curve)
        if curve.name not in PHYSICS_AND_TASK_SHIFTS or strongest is None or base is None:
            continue
        level, point, _ = strongest
        evidence.append(_compare(f"{curve.name}, {_scope(curve.cell)}", ("level 1", base),
                                 (f"{curve.name}={level}", point)))
    return _claim("j", evidence, SHIFTS_RECIPE,
                  "sim data with CoM, goal or object shifts beside the level-1 sim data")


def colour_mean_least(policies: list[PolicyResult]) -> Claim:
    """Claim k: at the strongest levels, the colour-mean shift beats every other shift."""
    curves = _shift_curves(policies)
    evidence = []
    for curve in curves:
        if curve.name != "color_mean" or (mean := _strongest(curve)) is None:
            continue
        for other in curves:
            found = _strongest(other)
            if other.cell != curve.cell or other.name == "color_mean" or found is None:
                continue
            evidence.append(_compare(
                f"color_mean vs {other.name}, {_scope(curve.cell)}",
                (f"color_mean={mean[0]}", mean[1]), (f"{other.name}={found[0]}", found[1])))
    return _claim("k", evidence, SHIFTS_RECIPE,
                  "the colour-mean shift and at least one other shift at their strongest levels")


def _alpha_move(curve: SweepCurve, base: AlphaPoint,
                strongest: tuple[object, AlphaPoint, tuple[AlphaPoint, ...]]) -> Evidence:
    """Did the best α rise at the strongest level? Decided when the strongest level's best α
    beats, at that level, the α that was best at level 1."""
    level, best, alphas = strongest
    scope = f"{curve.name}={level}, {_scope(curve.cell)}"
    same = next((p for p in alphas if abs(p.alpha - base.alpha) < 1e-12), None)
    if same is None or abs(best.alpha - base.alpha) < 1e-12:
        moved = "unchanged" if same is not None else "level 1's best α was not trained here"
        return Evidence(scope, UNDECIDED, f"best α at level 1: {base.alpha_label}, at "
                        f"{curve.name}={level}: {best.alpha_label} ({moved})", 0.0, float("nan"),
                        "a larger grid of α or more trials")
    found = _compare(scope, (f"best α at {curve.name}={level}", best),
                     ("level 1's best α at the same level", same))
    rises = best.alpha > base.alpha
    verdict = found.verdict if rises or found.verdict != HOLDS else FAILS
    direction = "rises" if rises else "falls"
    return Evidence(scope, verdict, f"best α {direction} {base.alpha_label} → {best.alpha_label}; "
                    + found.text, best.alpha - base.alpha, found.se, found.needed,
                    found.needed_count)


def best_alpha_rises(policies: list[PolicyResult]) -> Claim:
    """Claim l: the best α at the strongest colour-randomization and goal shift exceeds level
    1's best α, and beats it at that level beyond 2 SE."""
    evidence = []
    for curve in _shift_curves(policies):
        strongest, base = _strongest(curve), _level_one(curve)
        if curve.name in ALPHA_SHIFTS and strongest is not None and base is not None:
            evidence.append(_alpha_move(curve, base, strongest))
    return _claim("l", evidence, SHIFTS_RECIPE,
                  "colour-randomization or goal shifts at several α beside the level-1 sim data")


def physics_gap_matters(policies: list[PolicyResult]) -> Claim:
    """Claim m: sim data without the physics gap beats the level-1 (or plain) sim data."""
    evidence = []
    for curve in shift_curves(policies):
        if curve.name != "variants" or curve.baseline is None:
            continue
        for level, point in zip(curve.levels, curve.points, strict=True):
            if level == "no_physics_gap":
                evidence.append(_compare(f"shift study, {_scope(curve.cell)}",
                                         ("no physics gap", point), ("level 1", curve.baseline)))
    evidence += _arm_pairs(onehot_comparison(policies).cells, "vanilla, no physics gap",
                           "vanilla", prefix="one-hot study, ")
    return _claim("m", evidence, SHIFTS_RECIPE,
                  f"sim data without the physics gap beside the plain sim data ({ONE_HOT_RECIPE} "
                  "also has them)")


def visual_gap_with_physics_gap(policies: list[PolicyResult]) -> Claim:
    """Claim n: vanilla beats vanilla without the visual gap; one-hot without the visual gap
    beats vanilla without it."""
    cells = onehot_comparison(policies).cells
    evidence = [
        *_arm_pairs(cells, "vanilla", "vanilla, no visual gap",
                    prefix="removing the visual gap, "),
        *_arm_pairs(cells, "one-hot, no visual gap", "vanilla, no visual gap",
                    prefix="one-hot recovers, "),
    ]
    return _claim("n", evidence, ONE_HOT_RECIPE,
                  "vanilla and one-hot policies on sim data with and without the visual gap")


def visual_gap_without_physics_gap(policies: list[PolicyResult]) -> Claim:
    """Claim o: without a physics gap, vanilla on neither gap beats vanilla with the visual
    gap."""
    evidence = _arm_pairs(onehot_comparison(policies).cells, "vanilla, no gap",
                          "vanilla, no physics gap", prefix="no physics gap, ")
    return _claim("o", evidence, ONE_HOT_RECIPE,
                  "sim data without the physics gap, with and without the visual gap")


# -- p, q, r. strategies -------------------------------------------------------------------------
def _zero(level: object) -> bool:
    return isinstance(level, int | float) and abs(float(level)) < 1e-12


def one_hot_improves(policies: list[PolicyResult]) -> Claim:
    """Claim p: one-hot beats vanilla per cell (and CFG at w = 0 beats vanilla)."""
    evidence = _arm_pairs(onehot_comparison(policies).cells, "one-hot", "vanilla",
                          prefix="one-hot, ")
    for curve in cfg_curves(policies):
        for level, point in zip(curve.levels, curve.points, strict=True):
            if _zero(level) and curve.baseline is not None:
                evidence.append(_compare(f"CFG w=0, {_scope(curve.cell)}", ("CFG w=0", point),
                                         ("vanilla", curve.baseline)))
    return _claim("p", evidence, ONE_HOT_RECIPE,
                  f"one-hot (or CFG w = 0, {CFG_RECIPE}) and vanilla policies of the same cells")


def cfg_no_gain(policies: list[PolicyResult]) -> Claim:
    """Claim q: the best w > 0 (the most favourable pick for CFG) gains nothing over vanilla."""
    evidence = []
    for curve in cfg_curves(policies):
        guided = [(lv, pt) for lv, pt in zip(curve.levels, curve.points, strict=True)
                  if not _zero(lv)]
        if not guided or curve.baseline is None:
            continue
        level, point = max(guided, key=lambda item: item[1].success)
        evidence.append(_compare(f"{_scope(curve.cell)} (best w of {len(guided)})",
                                 (f"CFG w={level}", point), ("vanilla", curve.baseline),
                                 no_gain=True))
    return _claim("q", evidence, CFG_RECIPE,
                  "CFG policies with w > 0 and vanilla policies of the same cells")


def losses_no_gain(policies: list[PolicyResult]) -> Claim:
    """Claim r: MMD and adversarial (best over α and λ) gain nothing over vanilla, per cell."""
    cells = loss_comparison(policies).cells
    evidence = [e for arm in ("MMD", "adversarial")
                for e in _arm_pairs(cells, arm, "vanilla", prefix=f"{arm}, ", no_gain=True)]
    return _claim("r", evidence, LOSSES_RECIPE,
                  "MMD or adversarial policies and vanilla policies of the same cells")


def configuration_claims(policies: Sequence[PolicyResult]) -> list[Claim]:
    """Claims g–r on one sweep's evaluated policies, in key order."""
    chosen = [p for p in policies if p.n_trials]
    return [
        real_world_cotraining(chosen),
        mixing_beats_pretraining(chosen),
        finetuning_cotrained_no_gain(chosen),
        shifts_hurt(chosen),
        colour_mean_least(chosen),
        best_alpha_rises(chosen),
        physics_gap_matters(chosen),
        visual_gap_with_physics_gap(chosen),
        visual_gap_without_physics_gap(chosen),
        one_hot_improves(chosen),
        cfg_no_gain(chosen),
        losses_no_gain(chosen),
    ]
