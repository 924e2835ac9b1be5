"""MVSNet's view-selection score (NumPy): how well two views triangulate the points both see.

``s(i, j) = sum_p G(theta_ij(p))`` over the points ``p`` seen by both views, where
``theta_ij(p)`` is the triangulation angle at ``p`` (degrees, between the rays from ``p`` to the
two camera centres) and ``G`` is a Gaussian centred at ``theta0`` with width ``sigma1`` below it
and ``sigma2`` above (Yao et al., MVSNet, ECCV 2018: ``theta0 = 5``, ``sigma1 = 1``,
``sigma2 = 10``). Two forms of the visibility: a dense ``(V, P)`` matrix (small point sets, the
synthetic rig) and sparse observations (point, view) as a structure-from-motion model's tracks give.
"""

from __future__ import annotations

import numpy as np

_CHUNK = 4_000_000  # pair angles computed at once by the sparse form (bounds its memory)


def triangulation_weight(
    theta: np.ndarray, theta0: float = 5.0, sigma1: float = 1.0, sigma2: float = 10.0
) -> np.ndarray:
    """``G(theta)`` for angles in degrees: ``exp(-(theta - theta0)^2 / (2 sigma^2))``, ``sigma`` as above."""
    sigma = np.where(theta <= theta0, sigma1, sigma2)
    return np.exp(-((theta - theta0) ** 2) / (2 * sigma**2))


def view_selection_scores(
    centers: np.ndarray,
    points: np.ndarray,
    visible: np.ndarray,
    theta0: float = 5.0,
    sigma1: float = 1.0,
    sigma2: float = 10.0,
) -> np.ndarray:
    """MVSNet's view-selection score ``s(i, j) = sum_p G(theta_ij(p))`` over points seen by both views.

    ``theta_ij(p)`` is the triangulation angle at ``p`` (degrees); ``G`` is a Gaussian centred
    at ``theta0`` with width ``sigma1`` below it and ``sigma2`` above. ``centers`` ``(V, 3)``,
    ``points`` ``(P, 3)``, ``visible`` ``(V, P)`` bool. Returns ``(V, V)`` with a zero diagonal.
    """
    rays = centers[:, None, :] - points[None]  # (V, P, 3)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    n = len(centers)
    scores = np.zeros((n, n))
    for i in range(n):
        cos = np.clip(np.einsum("pk,vpk->vp", rays[i], rays), -1, 1)
        theta = np.degrees(np.arccos(cos))
        g = triangulation_weight(theta, theta0, sigma1, sigma2) * (visible[i] & visible)
        scores[i] = g.sum(axis=1)
        scores[i, i] = 0
    return scores


def view_selection_scores_sparse(
    centers: np.ndarray,
    points: np.ndarray,
    point_index: np.ndarray,
    view_index: np.ndarray,
    theta0: float = 5.0,
    sigma1: float = 1.0,
    sigma2: float = 10.0,
) -> np.ndarray:
    """The same score from observations: view ``view_index[m]`` sees point ``point_index[m]`` (``(M,)`` ints).

    Work and memory grow with the sum over points of their track length squared, not with
    ``V x P``, so a model of thousands of images and millions of points fits. Repeated
    observations of a point by one view count once. Returns ``(V, V)``, symmetric, zero diagonal.
    """
    n_views = len(centers)
    scores = np.zeros((n_views, n_views))
    obs = np.unique(np.stack([np.asarray(point_index, np.int64), np.asarray(view_index, np.int64)], 1), axis=0)
    if len(obs) == 0:
        return scores
    pts, views = obs[:, 0], obs[:, 1]  # sorted by point, then view
    rays = centers[views] - points[pts]
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    starts = np.flatnonzero(np.r_[True, pts[1:] != pts[:-1]])
    lengths = np.diff(np.r_[starts, len(pts)])
    for length in np.unique(lengths[lengths >= 2]):
        first = starts[lengths == length]
        a, b = np.triu_indices(int(length), k=1)
        per_chunk = max(1, _CHUNK // len(a))
        for k in range(0, len(first), per_chunk):
            rows = first[k : k + per_chunk, None] + np.arange(length)  # (n, L) observation rows of each point
            cos = np.clip(np.einsum("npk,npk->np", rays[rows[:, a]], rays[rows[:, b]]), -1, 1)
            g = triangulation_weight(np.degrees(np.arccos(cos)), theta0, sigma1, sigma2)
            np.add.at(scores, (views[rows[:, a]], views[rows[:, b]]), g)
    scores += scores.T
    return scores
