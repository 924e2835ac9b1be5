"""DTU point-cloud evaluation: the official MATLAB protocol, re-implemented with numpy + ``cKDTree``.

Reproduces ``BaseEvalMain_web.m`` / ``PointCompareMain.m`` / ``MaxDistCP.m`` / ``reducePts_haa.m``
and ``ComputeStat_web.m`` of the DTU MVS benchmark. Units are those of the ground truth (mm for
DTU and for the synthetic data); defaults are the official ones (``dst`` 0.2, ``MaxDist`` 20).

1. The estimate is reduced to a minimum point spacing (:func:`reduce_points`, ``reducePts_haa``).
2. Accuracy ("data to stl"): reduced estimate points inside the observability mask
   (:func:`in_obs_mask`); their distance to the nearest STL point.
3. Completeness ("stl to data"): STL points strictly above the ground plane (``P . [x, 1] > 0``);
   their distance to the nearest reduced estimate point. Accuracy uses the mask only and
   completeness the plane only, as ``PointCompareMain`` / ``ComputeStat_web`` do (the common
   summary, "mask and plane for accuracy, distances capped", is looser than the code).
4. As ``ComputeStat_web``, distances ``>= max_dist`` are *excluded* from both means (not capped):
   ``acc = mean(Ddata(Ddata < MaxDist))``. ``MaxDistCP`` gives every point outside its blocks of
   side ``MaxDist`` from ``BB[0]`` the distance ``MaxDist``, so those points are excluded too.
5. ``overall = (acc + comp) / 2``. Not in the MATLAB code: precision (recall) at ``tau`` is the
   fraction of the in-mask estimate (above-plane STL) points with a distance ``<= tau``, the
   excluded points counting as misses; ``fscore = 2PR / (P + R)``, 0 when both are 0.

A mean over no points (an empty estimate, or none inside the mask) is NaN; precision, recall and
f-score of an empty estimate are 0. The synthetic data (``mvsself.data.synthetic``) writes its
ground truth with the same writers, so it goes through the same code path as real DTU scans.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from mvsself.eval.point_scoring import StageClock, kd_tree
from mvsself.io.dtu_gt import ObsMask, read_obs_mask, read_plane
from mvsself.io.ply import read_ply
from mvsself.types import EvalGroundTruth

REDUCE_SPACING = 0.2  # dst of BaseEvalMain_web.m, mm
MAX_DIST = 20.0  # MaxDist of PointCompareMain.m, mm
_ROW = 16  # neighbours per k-nearest row of the reduction; points with more take a slower path


@dataclass
class DTUGroundTruth:
    """STL points ``(M, 3)``, observability mask and ground plane ``P`` ``(4,)`` of one scan.

    The KD-tree of the STL points and the above-plane selection are built once, on first use, so
    that many clouds can be evaluated against one loaded ground truth.
    """

    points: np.ndarray
    obs_mask: ObsMask
    plane: np.ndarray

    @cached_property
    def tree(self) -> cKDTree:
        return kd_tree(self.points)

    @cached_property
    def above_plane(self) -> np.ndarray:
        return above_plane(self.points, self.plane)


def load_dtu_ground_truth(eval_gt: EvalGroundTruth) -> DTUGroundTruth:
    """Read ``stl{N:03d}_total.ply``, ``ObsMask{N}_10.mat`` and ``Plane{N}.mat`` of a scene."""
    missing = [name for name in ("points", "obs_mask", "plane") if getattr(eval_gt, name) is None]
    if missing:
        raise ValueError(f"DTU evaluation needs the ground-truth files {missing}, not found: {eval_gt}")
    points = read_ply(eval_gt.points).points.astype(np.float64)
    return DTUGroundTruth(points, read_obs_mask(eval_gt.obs_mask), read_plane(eval_gt.plane))


def in_obs_mask(points: np.ndarray, obs: ObsMask) -> np.ndarray:
    """``(N,)`` bool: the point falls in a true voxel of the mask.

    MATLAB: ``Qv = round((Q - BB(1,:)) / Res + 1)`` (1-based, half away from zero), valid in
    ``1..size``. The 0-based voxel is ``floor((Q - BB[0]) / Res + 0.5)``, valid in ``0..size-1``.
    """
    idx = np.floor((points - obs.bbox[0]) / obs.resolution + 0.5)
    shape = np.array(obs.mask.shape)
    inside = ((idx >= 0) & (idx < shape)).all(axis=1)
    result = np.zeros(len(points), dtype=bool)
    i = idx[inside].astype(np.intp)
    result[inside] = obs.mask[i[:, 0], i[:, 1], i[:, 2]]
    return result


def above_plane(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: ``P . [x, 1] > 0`` (``StlAbovePlane``)."""
    return points @ plane[:3] + plane[3] > 0


def _in_blocks(points: np.ndarray, bbox: np.ndarray, max_dist: float) -> np.ndarray:
    """Points ``MaxDistCP`` looks at: in its blocks, ``BB[0] + [0, floor((BB[1] - BB[0]) / MaxDist) + 1) * MaxDist``."""
    high = bbox[0] + (np.floor((bbox[1] - bbox[0]) / max_dist) + 1) * max_dist
    return ((points >= bbox[0]) & (points < high)).all(axis=1)


def reduce_points(
    points: np.ndarray,
    spacing: float = REDUCE_SPACING,
    order: np.ndarray | None = None,
    seed: int | None = 0,
    chunk: int = 1 << 16,
) -> np.ndarray:
    """``reducePts_haa``: ``(N,)`` bool mask of the points kept, greedily in ``order``.

    Each point still present when its turn comes is kept and removes every other point within
    ``spacing`` (inclusive, as ``rangesearch``). Kept points are more than ``spacing`` apart and
    every removed point has a kept point within ``spacing``. MATLAB visits the points in a random
    permutation (``randperm``); here ``order`` if given, else a permutation drawn from ``seed``,
    else (``seed=None``) the input order. The result depends on the order, not its statistics.
    """
    n = len(points)
    keep = np.ones(n + 1, dtype=bool)  # keep[n]: target of the padding of the neighbour rows
    if n == 0:
        return keep[:n]
    if order is None:
        order = np.arange(n) if seed is None else np.random.default_rng(seed).permutation(n)
    tree = kd_tree(points)
    rank = np.empty(n, dtype=np.intp)
    rank[tree.indices] = np.arange(n)  # position in the tree's leaf order: nearby points, nearby ranks
    for start in range(0, n, chunk):
        ids = order[start : start + chunk]
        ids = ids[keep[ids]]  # points removed by earlier chunks need no neighbour search
        if not len(ids):
            continue
        by_rank = np.argsort(rank[ids])
        rows = np.empty((len(ids), _ROW), dtype=np.intp)
        rows[by_rank], crowded = _neighbours(tree, points, ids[by_rank], spacing)
        for pos, i in enumerate(ids.tolist()):
            if keep[i]:
                keep[rows[pos] if i not in crowded else crowded[i]] = False
                keep[i] = True
    return keep[:n]


def _neighbours(tree: cKDTree, points: np.ndarray, ids: np.ndarray, radius: float) -> tuple[np.ndarray, dict]:
    """Points within ``radius`` (inclusive) of ``points[ids]``: ``(len(ids), _ROW)`` rows padded with
    ``tree.n``, and ``{id: all of them}`` for the ids with more than fit in a row.

    ``ids`` in the tree's leaf order: nearby queries one after the other are several times faster.
    A k-nearest query with an upper bound is ~3x faster than ``query_ball_point`` (no Python lists).
    """
    bound = np.nextafter(radius, np.inf)  # the bound is exclusive, rangesearch is not
    dist, rows = tree.query(points[ids], k=_ROW, distance_upper_bound=bound, workers=-1)
    rows[dist > radius] = tree.n
    full = np.flatnonzero(dist[:, -1] <= radius)
    crowded = {}
    if len(full):
        near = tree.query_ball_point(points[ids[full]], radius, workers=-1, return_sorted=False)
        crowded = dict(zip(ids[full].tolist(), near, strict=True))
    return rows, crowded


def _nearest(tree: cKDTree, queries: np.ndarray, own_tree: cKDTree, select: np.ndarray, max_dist: float) -> np.ndarray:
    """Distance from ``queries[select]`` to the nearest ``tree`` point; ``inf`` elsewhere and beyond ``max_dist``.

    ``own_tree`` is a tree of ``queries``: querying in its leaf order (nearby queries one after the
    other) is 3-4x faster than in file or random order.
    """
    dist = np.full(len(queries), np.inf)
    ids = own_tree.indices[select[own_tree.indices]]
    if tree.n and len(ids):
        found, _ = tree.query(queries[ids], k=1, distance_upper_bound=max_dist, workers=-1)
        dist[ids] = np.where(found < max_dist, found, np.inf)
    return dist


@dataclass
class DTUDistances:
    """Per-point distances of one evaluation (``BaseEval`` of ``PointCompareMain``).

    ``data_dist`` / ``stl_dist`` are ``inf`` where ``MaxDistCP`` would give ``>= MaxDist`` (and
    for the estimate points outside the mask, which are never used).
    """

    data: np.ndarray  # (K, 3) the reduced estimate
    data_index: np.ndarray  # (K,) their indices in the input cloud
    data_dist: np.ndarray  # (K,) data -> stl
    data_in_mask: np.ndarray  # (K,) bool
    stl_dist: np.ndarray  # (M,) stl -> data
    stl_above_plane: np.ndarray  # (M,) bool
    n_input: int


def dtu_distances(
    points_est: np.ndarray,
    gt: DTUGroundTruth,
    reduce_spacing: float = REDUCE_SPACING,
    max_dist: float = MAX_DIST,
    seed: int | None = 0,
    timings: dict[str, float] | None = None,
) -> DTUDistances:
    """Reduce the estimate ``(N, 3)`` and compute both directions' distances (scene units).

    ``timings``, if given, receives the seconds of ``reduce``, ``gt_tree`` (0 once cached),
    ``acc`` and ``comp``.
    """
    clock = StageClock(timings)
    points_est = np.asarray(points_est, dtype=np.float64).reshape(-1, 3)
    if not np.isfinite(points_est).all():
        raise ValueError(f"{int((~np.isfinite(points_est)).any(axis=1).sum())} estimated points are NaN/inf")
    keep = reduce_points(points_est, reduce_spacing, seed=seed) if reduce_spacing > 0 else None
    data_index = np.flatnonzero(keep) if keep is not None else np.arange(len(points_est))
    data = points_est[data_index]
    clock("reduce")
    gt.tree  # noqa: B018 (built and cached here so that its time is not counted as accuracy)
    clock("gt_tree")
    data_tree = kd_tree(data)
    bbox = gt.obs_mask.bbox
    in_mask = in_obs_mask(data, gt.obs_mask)
    # Only in-mask estimate points are ever used, so only they are searched.
    data_dist = _nearest(gt.tree, data, data_tree, in_mask & _in_blocks(data, bbox, max_dist), max_dist)
    clock("acc")
    stl_look = gt.above_plane & _in_blocks(gt.points, bbox, max_dist)
    stl_dist = _nearest(data_tree, gt.points, gt.tree, stl_look, max_dist)
    clock("comp")
    return DTUDistances(data, data_index, data_dist, in_mask, stl_dist, gt.above_plane, len(points_est))


def _mean(values: np.ndarray) -> float:
    return float(values.mean()) if len(values) else float("nan")


def _fraction(hits: np.ndarray) -> float:
    return float(hits.mean()) if len(hits) else 0.0


def dtu_scores(distances: DTUDistances, thresholds: Sequence[float] = (0.5,)) -> dict[str, float]:
    """``ComputeStat_web`` means plus precision / recall / f-score, keyed ``pcd/...``.

    The plain ``pcd/precision``, ``pcd/recall``, ``pcd/fscore`` are at ``thresholds[0]``; with more
    than one threshold every threshold also gets ``pcd/precision_<t:g>`` etc. Counts: ``n_input``
    (estimate points given), ``n_reduced``, ``n_in_mask``, ``n_acc`` (in the accuracy mean),
    ``n_gt_above`` (STL points above the plane), ``n_comp`` (in the completeness mean).
    """
    data = distances.data_dist[distances.data_in_mask]
    stl = distances.stl_dist[distances.stl_above_plane]
    data_used, stl_used = data[np.isfinite(data)], stl[np.isfinite(stl)]
    acc, comp = _mean(data_used), _mean(stl_used)
    result = {"pcd/acc": acc, "pcd/comp": comp, "pcd/overall": (acc + comp) / 2}
    for k, tau in enumerate(thresholds):
        precision, recall = _fraction(data <= tau), _fraction(stl <= tau)
        fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
        scores = {"precision": precision, "recall": recall, "fscore": fscore}
        if k == 0:
            result.update({f"pcd/{name}": value for name, value in scores.items()})
        if len(thresholds) > 1:
            result.update({f"pcd/{name}_{tau:g}": value for name, value in scores.items()})
    result.update(
        {
            "pcd/n_input": distances.n_input,
            "pcd/n_reduced": len(distances.data),
            "pcd/n_in_mask": len(data),
            "pcd/n_acc": len(data_used),
            "pcd/n_gt_above": len(stl),
            "pcd/n_comp": len(stl_used),
        }
    )
    return result


def evaluate_dtu_cloud(
    points_est: np.ndarray,
    gt: DTUGroundTruth,
    thresholds: Sequence[float] = (0.5,),
    reduce_spacing: float = REDUCE_SPACING,
    max_dist: float = MAX_DIST,
    seed: int | None = 0,
) -> dict[str, float]:
    """Score an estimated cloud ``(N, 3)`` (scene units, mm on DTU) with the official DTU protocol.

    ``seed`` fixes the reduction order (MATLAB: a fresh ``randperm``); ``None`` = input order.
    ``reduce_spacing=0`` skips the reduction. See the module docstring for the exact semantics.
    """
    return dtu_scores(dtu_distances(points_est, gt, reduce_spacing, max_dist, seed), thresholds)
