"""kNN attribution: which dataset did a predicted action chunk come from?"""

from __future__ import annotations

import numpy as np


def _flatten(name: str, array: np.ndarray) -> np.ndarray:
    values = np.asarray(array, dtype=float)
    if values.ndim == 0:
        raise ValueError(f"{name} must have a leading example axis, got a scalar")
    return values.reshape(len(values), -1)


def pair_distances(
    query_actions: np.ndarray,
    query_embeddings: np.ndarray,
    train_actions: np.ndarray,
    train_embeddings: np.ndarray,
    tau: float,
) -> np.ndarray:
    """Distances ‖A₁−A₂‖₂ + τ‖g(O₁)−g(O₂)‖₂ between every query and every training example.

    Args:
        query_actions: (q, ...) predicted action chunks.
        query_embeddings: (q, ...) observation embeddings g(O) of the queries.
        train_actions: (n, ...) training action chunks.
        train_embeddings: (n, ...) observation embeddings of the training examples.
        tau: Weight of the embedding distance (>= 0).

    Returns:
        A (q, n) array.
    """
    if tau < 0:
        raise ValueError(f"tau must be >= 0, got {tau}")
    qa, qe = (
        _flatten("query_actions", query_actions),
        _flatten("query_embeddings", query_embeddings),
    )
    ta, te = (
        _flatten("train_actions", train_actions),
        _flatten("train_embeddings", train_embeddings),
    )
    if len(qa) != len(qe) or len(ta) != len(te):
        raise ValueError(
            f"actions and embeddings need the same number of examples, got queries "
            f"{len(qa)}/{len(qe)}, training {len(ta)}/{len(te)}"
        )
    return _euclidean(qa, ta) + tau * _euclidean(qe, te)


def _euclidean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    squared = (a**2).sum(1)[:, None] + (b**2).sum(1)[None, :] - 2.0 * a @ b.T
    return np.sqrt(np.maximum(squared, 0.0))


def knn_target_shares(
    query_actions: np.ndarray,
    query_embeddings: np.ndarray,
    train_actions: np.ndarray,
    train_embeddings: np.ndarray,
    train_is_target: np.ndarray,
    k: int = 3,
    tau: float = 1.0,
    batch: int = 1024,
) -> np.ndarray:
    """Share of each query's k nearest training examples that come from D_T.

    Ties at the k-th distance are broken by training-example order (stable sort), so the
    result is deterministic.

    Args:
        query_actions: (q, ...) predicted action chunks of a rollout.
        query_embeddings: (q, ...) observation embeddings of the rollout.
        train_actions: (n, ...) action chunks of D_T ∪ D_S.
        train_embeddings: (n, ...) their observation embeddings.
        train_is_target: (n,) True where the training example is from D_T.
        k: Neighbours per query (1 <= k <= n).
        tau: Weight of the embedding distance.
        batch: Queries per distance block (bounds memory at batch × n floats).

    Returns:
        (q,) shares in [0, 1].
    """
    is_target = np.asarray(train_is_target, dtype=bool)
    n = len(is_target)
    if not 1 <= k <= n:
        raise ValueError(f"k must be in [1, {n}] (the number of training examples), got {k}")
    if len(train_actions) != n:
        raise ValueError(
            f"train_is_target must have one entry per training example ({len(train_actions)}), "
            f"got {n}"
        )
    shares = []
    for start in range(0, len(query_actions), batch):
        stop = start + batch
        distances = pair_distances(
            query_actions[start:stop],
            query_embeddings[start:stop],
            train_actions,
            train_embeddings,
            tau,
        )
        nearest = np.argsort(distances, axis=1, kind="stable")[:, :k]
        shares.append(is_target[nearest].mean(axis=1))
    return np.concatenate(shares) if shares else np.zeros(0)
