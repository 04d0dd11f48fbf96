"""The power-law intervals' cluster bootstrap against ``scipy.stats.bootstrap``.

``fit_power_law`` keeps its own percentile bootstrap (:func:`cotrainctl.analysis.power_laws.
_bootstrap_ci`). scipy can draw the same resamples — pass the cluster indices as the data and
refit inside the statistic — and then gives the same intervals (to an ulp: it interpolates
the percentiles with its own ``stats.quantile``) in about the same time (30 policies × 4
checkpoints, 1000 resamples: 0.04–0.18 s each on a loaded 2-core machine, the two within
15 % of each other in one run). It differs where a resample's design is rank-deficient (a
draw that misses every policy of one |D_S| or |D_T|, frequent with few policies): the
hand-written bootstrap skips that resample, scipy has no way to skip one, and a NaN
statistic makes its interval NaN.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import stats

from cotrainctl.analysis.power_laws import fit_power_law

TRUE_A, TRUE_B = -0.3, -0.5


def synthetic(policies: list[tuple[int, int]], checkpoints: int, seed: int
              ) -> tuple[np.ndarray, ...]:
    """log L = a log S + b log T + policy effect (σ 0.2) + checkpoint noise (σ 0.05)."""
    rng = np.random.default_rng(seed)
    sim, target, values, groups = [], [], [], []
    for policy, (s, t) in enumerate(policies):
        effect = rng.normal(0, 0.2)
        for _ in range(checkpoints):
            sim.append(s)
            target.append(t)
            values.append(math.exp(TRUE_A * math.log(s) + TRUE_B * math.log(t) + effect
                                   + rng.normal(0, 0.05)))
            groups.append(policy)
    return np.array(sim), np.array(target), np.array(values), np.array(groups)


def scipy_cluster_ci(sim, target, values, groups, n_resamples: int, seed: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The same cluster bootstrap written with ``scipy.stats.bootstrap`` (percentile)."""
    design = np.column_stack([np.ones(len(sim)), np.log(sim), np.log(target)])
    log_values = np.log(values)
    _, cluster_of = np.unique(groups, return_inverse=True)
    members = [np.flatnonzero(cluster_of == c) for c in range(int(cluster_of.max()) + 1)]

    def exponents(chosen: np.ndarray) -> np.ndarray:
        index = np.concatenate([members[int(c)] for c in chosen])
        if np.linalg.matrix_rank(design[index]) < 3:
            return np.array([np.nan, np.nan])
        coef, *_ = np.linalg.lstsq(design[index], log_values[index], rcond=None)
        return coef[1:]

    result = stats.bootstrap((np.arange(len(members)),), exponents, n_resamples=n_resamples,
                             vectorized=False, method="percentile", confidence_level=0.95,
                             rng=np.random.default_rng(seed))
    return result.confidence_interval.low, result.confidence_interval.high


MANY = [(s, t) for s in (100, 250, 500, 2000, 4000) for t in (10, 50, 150) for _ in range(2)]
FEW = [(s, t) for s in (100, 1000) for t in (10, 100)]


def test_many_policies_scipy_gives_the_same_interval_bits() -> None:
    sim, target, values, groups = synthetic(MANY, checkpoints=4, seed=7)
    fit = fit_power_law(sim, target, values, n_bootstrap=1000, seed=3, groups=groups)
    low, high = scipy_cluster_ci(sim, target, values, groups, 1000, 3)
    # the same resamples and fits; scipy reads the percentiles with its own ``stats.quantile``
    # (linear, like ``np.percentile``), which can round the interpolation 1 ulp apart
    ours = np.array([fit.a_ci, fit.b_ci])
    np.testing.assert_allclose(ours, np.column_stack([low, high]), rtol=1e-15, atol=0)
    assert fit.a_ci == PINNED_MANY_A and fit.b_ci == PINNED_MANY_B


def test_few_policies_skipped_resamples_keep_an_interval_scipy_loses() -> None:
    sim, target, values, groups = synthetic(FEW, checkpoints=3, seed=0)
    fit = fit_power_law(sim, target, values, n_bootstrap=1000, seed=0, groups=groups)
    assert fit.a_ci == PINNED_FEW_A and fit.b_ci == PINNED_FEW_B
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        low, high = scipy_cluster_ci(sim, target, values, groups, 1000, 0)
    assert np.isnan(low).all() and np.isnan(high).all()


PINNED_MANY_A = (-0.31908711190806166, -0.2292845102171877)
PINNED_MANY_B = (-0.5385173123998875, -0.4400497062998384)
PINNED_FEW_A = (-0.4902353353972849, -0.3898567829922821)
PINNED_FEW_B = (-0.6433544304753755, -0.5429758780703726)
