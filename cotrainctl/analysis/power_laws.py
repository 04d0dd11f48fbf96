"""Power-law fits of target metrics (test loss, action MSE) in |D_S| and |D_T|."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class PowerLawFit:
    """L = c · |D_S|^a · |D_T|^b fitted by least squares on log L.

    Attributes:
        c: The constant.
        a: Exponent on |D_S|.
        b: Exponent on |D_T|.
        r2: Coefficient of determination of the fit in log space.
        n_points: Points fitted.
        a_ci: Bootstrap confidence interval of ``a`` (NaNs when not computed).
        b_ci: Bootstrap confidence interval of ``b``.
        confidence: Level of the intervals.
    """

    c: float
    a: float
    b: float
    r2: float
    n_points: int
    a_ci: tuple[float, float]
    b_ci: tuple[float, float]
    confidence: float

    def predict(self, sim_demos: np.ndarray, target_demos: np.ndarray) -> np.ndarray:
        """The fitted L at the given sizes."""
        return (
            self.c
            * np.asarray(sim_demos, float) ** self.a
            * np.asarray(target_demos, float) ** self.b
        )


@dataclass(frozen=True)
class LineFit:
    """L = c · x^slope, fitted in log–log space (one line of the power-law figure)."""

    c: float
    slope: float
    r2: float


def _lstsq_log(design: np.ndarray, log_values: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares coefficients and R² of log values on a design matrix."""
    coef, *_ = np.linalg.lstsq(design, log_values, rcond=None)
    residual = log_values - design @ coef
    total = float(np.sum((log_values - log_values.mean()) ** 2))
    r2 = 1.0 - float(np.sum(residual**2)) / total if total > 0 else 1.0
    return coef, r2


def _check_positive(name: str, values: np.ndarray) -> None:
    if np.any(~np.isfinite(values)) or np.any(values <= 0):
        bad = values[(~np.isfinite(values)) | (values <= 0)][0]
        raise ValueError(f"{name} must be finite and > 0 for a log-log fit, got {bad:g}")


def fit_power_law(
    sim_demos: ArrayLike,
    target_demos: ArrayLike,
    values: ArrayLike,
    n_bootstrap: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
    groups: ArrayLike | None = None,
) -> PowerLawFit:
    """Fit L = c·|D_S|^a·|D_T|^b by least squares on log L = log c + a log|D_S| + b log|D_T|.

    Confidence intervals come from a nonparametric bootstrap (percentile intervals); resamples
    whose design is rank-deficient are skipped. With ``groups`` (one label per point, e.g. the
    policy a checkpoint belongs to) the bootstrap resamples whole groups (a cluster bootstrap):
    the checkpoints of one policy share its data and seed, so they are not independent points,
    and resampling them one by one gives intervals far too narrow.

    Args:
        sim_demos: |D_S| per point (> 0).
        target_demos: |D_T| per point (> 0); needs at least two distinct values.
        values: The metric per point (> 0).
        n_bootstrap: Bootstrap resamples (0 skips the intervals).
        confidence: Level of the intervals.
        seed: Seed of the bootstrap.
        groups: Cluster label per point (None: every point is its own cluster).

    Returns:
        The fit.
    """
    sim = np.asarray(sim_demos, dtype=float)
    target = np.asarray(target_demos, dtype=float)
    metric = np.asarray(values, dtype=float)
    if not len(sim) == len(target) == len(metric):
        raise ValueError(
            f"sim_demos, target_demos and values must have the same length, got "
            f"{len(sim)}, {len(target)}, {len(metric)}"
        )
    for name, array in (("sim_demos", sim), ("target_demos", target), ("values", metric)):
        _check_positive(name, array)
    design = np.column_stack([np.ones_like(sim), np.log(sim), np.log(target)])
    if len(metric) < 4 or np.linalg.matrix_rank(design) < 3:
        raise ValueError(
            "fit_power_law needs at least 4 points with at least two distinct |D_S| and two "
            f"distinct |D_T|, got {len(metric)} points, |D_S| {sorted(set(sim.tolist()))}, "
            f"|D_T| {sorted(set(target.tolist()))}"
        )
    if groups is None:
        labels = np.arange(len(metric))
    else:
        labels = np.asarray(groups)
        if len(labels) != len(metric):
            raise ValueError(f"groups must have one label per point, got {len(labels)} labels "
                             f"for {len(metric)} points")
    log_metric = np.log(metric)
    coef, r2 = _lstsq_log(design, log_metric)
    a_ci, b_ci = _bootstrap_ci(design, log_metric, n_bootstrap, confidence, seed, labels)
    return PowerLawFit(
        c=float(np.exp(coef[0])),
        a=float(coef[1]),
        b=float(coef[2]),
        r2=r2,
        n_points=len(metric),
        a_ci=a_ci,
        b_ci=b_ci,
        confidence=confidence,
    )


def _bootstrap_ci(
    design: np.ndarray, log_metric: np.ndarray, n_bootstrap: int, confidence: float, seed: int,
    labels: np.ndarray,
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Percentile bootstrap intervals of the two exponents, resampling clusters of points.

    Written by hand rather than with ``scipy.stats.bootstrap`` (scipy 1.17): scipy resamples
    observations, not clusters, but given the cluster indices as its data and this refit as
    its statistic it draws these very resamples and gives these intervals (to an ulp) in the
    same time. It cannot skip a resample, though: a rank-deficient one (a draw that misses
    every policy of one |D_S| or |D_T|, frequent with a handful of policies) can only return
    NaN, and one NaN makes scipy's interval NaN where this one drops the draw
    (``tests/analysis/test_bootstrap_library.py``).
    """
    nan_pair = (float("nan"), float("nan"))
    if n_bootstrap <= 0:
        return nan_pair, nan_pair
    rng = np.random.default_rng(seed)
    _, cluster_of = np.unique(labels, return_inverse=True)
    members = [np.flatnonzero(cluster_of == c) for c in range(int(cluster_of.max()) + 1)]
    n_clusters = len(members)
    samples = []
    for _ in range(n_bootstrap):
        chosen = rng.integers(0, n_clusters, size=n_clusters)
        index = np.concatenate([members[c] for c in chosen])
        resampled = design[index]
        if np.linalg.matrix_rank(resampled) < 3:
            continue
        coef, *_ = np.linalg.lstsq(resampled, log_metric[index], rcond=None)
        samples.append(coef[1:])
    if not samples:
        return nan_pair, nan_pair
    draws = np.asarray(samples)
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(draws, [tail, 100.0 - tail], axis=0)
    return (float(low[0]), float(high[0])), (float(low[1]), float(high[1]))


def fit_line_loglog(x: ArrayLike, values: ArrayLike) -> LineFit:
    """Fit L = c·x^slope in log–log space (needs two distinct x)."""
    xs = np.asarray(x, dtype=float)
    metric = np.asarray(values, dtype=float)
    _check_positive("x", xs)
    _check_positive("values", metric)
    if len(set(xs.tolist())) < 2:
        raise ValueError(f"fit_line_loglog needs two distinct x, got {sorted(set(xs.tolist()))}")
    design = np.column_stack([np.ones_like(xs), np.log(xs)])
    coef, r2 = _lstsq_log(design, np.log(metric))
    return LineFit(c=float(np.exp(coef[0])), slope=float(coef[1]), r2=r2)
