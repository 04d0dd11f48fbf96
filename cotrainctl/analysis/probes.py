"""Binary probes: can a linear classifier tell sim from target features of a policy?"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize
from scipy.special import expit, log_expit


@dataclass(frozen=True)
class ProbeFit:
    """A fitted logistic-regression probe and its held-out accuracy.

    Attributes:
        accuracy: Accuracy on the held-out examples.
        train_accuracy: Accuracy on the training examples.
        n_train: Training examples.
        n_test: Held-out examples.
        weights: Weights on the standardized features.
        bias: The intercept.
    """

    accuracy: float
    train_accuracy: float
    n_train: int
    n_test: int
    weights: np.ndarray
    bias: float


def stratified_split(
    labels: np.ndarray, test_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Train and test indices holding out ``test_fraction`` of each class (at least one)."""
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    rng = np.random.default_rng(seed)
    train, test = [], []
    for value in (0, 1):
        index = rng.permutation(np.flatnonzero(labels == value))
        if len(index) < 2:
            raise ValueError(
                f"each class needs at least 2 examples for a held-out split, class {value} "
                f"has {len(index)}"
            )
        n_test = min(max(1, round(test_fraction * len(index))), len(index) - 1)
        test.append(index[:n_test])
        train.append(index[n_test:])
    return np.sort(np.concatenate(train)), np.sort(np.concatenate(test))


def grouped_split(
    labels: np.ndarray, groups: np.ndarray, test_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Like :func:`stratified_split`, but whole groups (episodes) go to one side.

    Windows of one episode are strongly correlated; holding out single windows would let a
    probe recognise an episode it has seen. Per class, groups are held out in a seeded random
    order until at least ``test_fraction`` of the class's examples are held out (at least one
    group held out, at least one kept).
    """
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    groups = np.asarray(groups)
    if groups.shape != labels.shape:
        raise ValueError(f"groups must have shape {labels.shape}, got {groups.shape}")
    rng = np.random.default_rng(seed)
    test_mask = np.zeros(len(labels), dtype=bool)
    for value in (0, 1):
        members = labels == value
        names = rng.permutation(np.unique(groups[members]))
        if len(names) < 2:
            raise ValueError(
                f"each class needs examples from at least 2 episodes for a held-out split, "
                f"class {value} has {len(names)}"
            )
        wanted = test_fraction * members.sum()
        held = 0
        for name in names[:-1]:
            chosen = members & (groups == name)
            test_mask |= chosen
            held += int(chosen.sum())
            if held >= wanted:
                break
    return np.flatnonzero(~test_mask), np.flatnonzero(test_mask)


def _fit_logistic(features: np.ndarray, labels: np.ndarray, l2: float) -> tuple[np.ndarray, float]:
    """L2-regularised logistic regression by L-BFGS; returns (weights, bias)."""
    n, dim = features.shape
    signs = 2.0 * labels - 1.0

    def loss_and_grad(theta: np.ndarray) -> tuple[float, np.ndarray]:
        weights, bias = theta[:dim], theta[dim]
        margin = signs * (features @ weights + bias)
        loss = -np.mean(log_expit(margin)) + 0.5 * l2 * float(weights @ weights)
        coeff = -signs * expit(-margin) / n
        grad = np.concatenate([features.T @ coeff + l2 * weights, [coeff.sum()]])
        return float(loss), grad

    result = optimize.minimize(
        loss_and_grad, np.zeros(dim + 1), jac=True, method="L-BFGS-B", options={"maxiter": 500}
    )
    return result.x[:dim], float(result.x[dim])


def fit_probe(
    features: np.ndarray,
    labels: np.ndarray,
    test_fraction: float = 0.25,
    l2: float = 1e-3,
    seed: int = 0,
    groups: np.ndarray | None = None,
) -> ProbeFit:
    """Fit a logistic-regression probe of sim (0) vs target (1) and measure held-out accuracy.

    Features are flattened per example and standardized with the training split's mean and
    standard deviation; the split is stratified by label (and by episode with ``groups``).

    Args:
        features: (n, ...) features, e.g. observation embeddings or final U-Net activations.
        labels: (n,) 0 for sim, 1 for target.
        test_fraction: Fraction of each class held out.
        l2: L2 penalty on the weights.
        seed: Seed of the split.
        groups: (n,) episode of each example; when given, whole episodes are held out
            (:func:`grouped_split`), so the accuracy measures generalisation to unseen episodes.

    Returns:
        The probe and its accuracies.
    """
    x = np.asarray(features, dtype=float).reshape(len(features), -1)
    y = np.asarray(labels)
    if y.shape != (len(x),):
        raise ValueError(f"labels must have shape ({len(x)},), got {y.shape}")
    if not np.isin(y, (0, 1)).all():
        raise ValueError(f"labels must be 0 (sim) or 1 (target), got values {np.unique(y)}")
    y = y.astype(float)
    if groups is None:
        train, test = stratified_split(y, test_fraction, seed)
    else:
        train, test = grouped_split(y, np.asarray(groups), test_fraction, seed)
    mean = x[train].mean(axis=0)
    scale = x[train].std(axis=0)
    scale[scale == 0] = 1.0
    x = (x - mean) / scale
    weights, bias = _fit_logistic(x[train], y[train], l2)
    predictions = (x @ weights + bias > 0).astype(float)
    return ProbeFit(
        accuracy=float(np.mean(predictions[test] == y[test])),
        train_accuracy=float(np.mean(predictions[train] == y[train])),
        n_train=len(train),
        n_test=len(test),
        weights=weights,
        bias=bias,
    )
