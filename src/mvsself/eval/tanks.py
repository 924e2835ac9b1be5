"""Tanks and Temples point-cloud evaluation: precision, recall and f-score as the official toolbox.

Follows ``python_toolbox/evaluation`` of the TanksAndTemples repository (``run.py``,
``registration.py``, ``evaluation.py``), re-implemented on numpy arrays; the Open3D parts (ICP, the
crop volume) come from :mod:`mvsself.recon.registration`. Lengths are in the ground truth's unit
(metres); ``dTau`` is the per-scene threshold of :data:`SCENE_THRESHOLDS`.

Per scene the ground truth is ``<scene>.ply`` (GT frame), ``<scene>.json`` (an Open3D
``SelectionPolygonVolume``, GT frame), ``<scene>_trans.txt`` (``gt_T_colmap``, 4x4: the toolbox's
COLMAP SfM frame to the GT frame) and optionally ``<scene>_COLMAP_SfM.log`` (the COLMAP camera
poses, camera-to-world). The reconstruction is given in its own world frame:

1. Alignment (``run.py``: ``trajectory_alignment``). With no trajectory, the world frame is taken to
   be the COLMAP SfM frame and ``gt_T_world = gt_T_colmap``. With the reconstruction's camera poses
   ``world_T_cam`` the toolbox registers their centres to the ``gt_T_colmap``-mapped COLMAP centres
   (similarity, correspondence by index, RANSAC with a 0.2 inlier distance). *Difference:* here a
   least-squares similarity on all centres, refitted once on those within 0.2 (deterministic; the same
   answer for consistent trajectories). The toolbox's > 1600-frame video mapping is not supported.
2. Refinement (``run.py`` + ``registration.py``), three point-to-point ICPs *with scale*, each on the
   source mapped by the current transform, both clouds cropped to the volume:
   voxel ``dTau`` / distance ``80 dTau``; voxel ``dTau / 2`` / ``20 dTau``; then no voxel grid but,
   for clouds over 4 M points, every ``round(n / 4 M)``-th point / ``2 dTau``. The toolbox passes
   ``ICPConvergenceCriteria(1e-6, 20)`` positionally, which Open3D reads as ``relative_fitness=1e-6,
   relative_rmse=20`` with the default ``max_iteration=30``. Open3D stops once fitness and RMSE both
   change less than that, so each stage ends at the first update that leaves the fitness unchanged:
   after one update when its correspondence distance already covers every point, i.e. the refinement
   is often three ICP updates, not three converged ICPs. That effective criterion is the default
   (:data:`ICP_CRITERIA`), so scores stay comparable with published ones;
   ``icp_criteria=ICP_CRITERIA_INTENDED`` (20 iterations, 1e-6 both) converges.
   *Difference:* a fit Open3D returns as NaN (the pairs have no spread) keeps the previous transform;
   the toolbox would carry the NaN on.
3. Scoring (``evaluation.py``: ``EvaluateHisto``, ``get_f1_score_histo2``): the transformed
   reconstruction and the GT are cropped to the volume and voxel-downsampled at ``dTau / 2`` (both:
   the toolbox passes ``voxel_size = dTau / 2``); nearest-neighbour distances both ways (``cKDTree``
   here, Open3D's ``compute_point_cloud_distance`` there). Precision = fraction of reconstruction
   distances ``< dTau``, recall = fraction of GT distances ``< dTau`` (strictly less, as the toolbox;
   the DTU scores of :mod:`mvsself.eval.dtu` count ``<=``), f-score ``2PR / (P + R)``.
   *Differences:* when either cloud is empty after cropping all three are 0 (as the toolbox); when
   both P and R are 0 the f-score is 0 (the toolbox divides by zero). The precision/recall curves
   (:func:`precision_recall_curve`) use the toolbox's bins (``dTau / 100`` up to ``5 dTau``).

Normals the toolbox estimates before scoring are only used for its coloured output clouds: skipped.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from mvsself.eval.point_scoring import StageClock, kd_tree
from mvsself.io.errors import MVSFormatError
from mvsself.io.ply import read_ply
from mvsself.recon.registration import (
    CropVolume,
    icp_point_to_point,
    similarity_transform,
    transform_points,
    voxel_downsample,
)

# dTau of the training scenes, metres (``scenes_tau_dict`` of the toolbox).
SCENE_THRESHOLDS: dict[str, float] = {
    "Barn": 0.01,
    "Caterpillar": 0.005,
    "Church": 0.025,
    "Courthouse": 0.025,
    "Ignatius": 0.003,
    "Meetingroom": 0.01,
    "Truck": 0.005,
}


@dataclass(frozen=True)
class RefineStage:
    """One ICP of the refinement, in multiples of dTau; ``voxel=None``: uniform subsample instead."""

    voxel: float | None
    max_distance: float


REFINE_STAGES = (RefineStage(1.0, 80.0), RefineStage(0.5, 20.0), RefineStage(None, 2.0))
ICP_CRITERIA = {"relative_fitness": 1e-6, "relative_rmse": 20.0, "max_iteration": 30}  # what Open3D runs
ICP_CRITERIA_INTENDED = {"relative_fitness": 1e-6, "relative_rmse": 1e-6, "max_iteration": 20}  # what it reads as
UNIFORM_MAX_POINTS = 4_000_000  # MAX_POINT_NUMBER of registration.py
EVAL_VOXEL = 0.5  # EvaluateHisto's voxel size, in multiples of dTau
TRAJECTORY_INLIER_DISTANCE = 0.2  # trajectory_alignment's RANSAC distance, GT units
CURVE_STRETCH = 5  # plot_stretch of run.py: curves up to 5 dTau


@dataclass(eq=False)
class TanksGroundTruth:
    """Ground truth of one scene; points and volume in the GT frame (metres).

    The cropped and downsampled GT clouds and their KD-trees are built on first use per voxel size
    and kept, so many reconstructions can be scored against one loaded ground truth.
    """

    scene: str
    points: np.ndarray  # (M, 3) float64, GT frame
    crop: CropVolume
    gt_T_colmap: np.ndarray  # (4, 4) <scene>_trans.txt
    colmap_T_cam: np.ndarray | None = None  # (F, 4, 4) <scene>_COLMAP_SfM.log, camera-to-world
    threshold: float | None = None  # dTau; SCENE_THRESHOLDS[scene] when loaded for a known scene
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def in_crop(self) -> np.ndarray:
        """``(M,)`` bool: GT points inside the crop volume."""
        if "in_crop" not in self._cache:
            self._cache["in_crop"] = self.crop.contains(self.points)
        return self._cache["in_crop"]

    def cropped(self, voxel_size: float | None) -> np.ndarray:
        """GT points in the crop volume, voxel-downsampled (``None``: all of them)."""
        key = ("cropped", voxel_size)
        if key not in self._cache:
            points = self.points[self.in_crop]
            self._cache[key] = points if voxel_size is None else voxel_downsample(points, voxel_size)
        return self._cache[key]

    def tree(self, voxel_size: float) -> cKDTree:
        key = ("tree", voxel_size)
        if key not in self._cache:
            self._cache[key] = kd_tree(self.cropped(voxel_size))
        return self._cache[key]


def _scene_file(folder: Path, name: str, what: str) -> Path:
    path = folder / name
    if not path.is_file():
        raise MVSFormatError(path, f"file does not exist (Tanks and Temples ground truth: {what})")
    return path


def load_tanks_ground_truth(folder: str | Path, scene: str) -> TanksGroundTruth:
    """Read ``<scene>.ply``, ``<scene>.json``, ``<scene>_trans.txt`` and, if present, ``<scene>_COLMAP_SfM.log``.

    ``folder`` holds the files, or is their parent with a ``<scene>/`` folder (the toolbox's layout).
    A missing or malformed file raises :class:`MVSFormatError` naming it and what was expected.
    """
    folder = Path(folder)
    if not (folder / f"{scene}.ply").exists() and (folder / scene).is_dir():
        folder = folder / scene
    ply = _scene_file(folder, f"{scene}.ply", "the GT point cloud")
    crop = read_crop_volume(_scene_file(folder, f"{scene}.json", "the crop volume, an Open3D SelectionPolygonVolume"))
    gt_T_colmap = read_alignment(_scene_file(folder, f"{scene}_trans.txt", "the 4x4 alignment to the GT frame"))
    log = folder / f"{scene}_COLMAP_SfM.log"
    colmap_T_cam = read_log_trajectory(log) if log.is_file() else None
    points = read_ply(ply).points.astype(np.float64)
    if not np.isfinite(points).all():
        raise MVSFormatError(ply, "GT points contain NaN/inf")
    return TanksGroundTruth(scene, points, crop, gt_T_colmap, colmap_T_cam, SCENE_THRESHOLDS.get(scene))


def _number(path: Path, data: dict, key: str) -> float:
    value = data.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MVSFormatError(path, f"{key!r} must be a finite number, got {value!r}")
    return float(value)


def read_crop_volume(path: str | Path) -> CropVolume:
    """An Open3D ``SelectionPolygonVolume`` JSON file (``class_name``, ``orthogonal_axis``, ``axis_min``,
    ``axis_max``, ``bounding_polygon``: a list of ``[x, y, z]``; optional ``version_major`` 1,
    ``version_minor`` 0, as Open3D requires)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise MVSFormatError(path, "file does not exist (an Open3D SelectionPolygonVolume JSON)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise MVSFormatError(path, f"not JSON ({error}); expected an Open3D SelectionPolygonVolume") from None
    if not isinstance(data, dict) or data.get("class_name") != "SelectionPolygonVolume":
        found = data.get("class_name") if isinstance(data, dict) else type(data).__name__
        raise MVSFormatError(path, f"expected a JSON object with class_name 'SelectionPolygonVolume', got {found!r}")
    if (data.get("version_major", 1), data.get("version_minor", 0)) != (1, 0):
        raise MVSFormatError(
            path,
            f"unsupported SelectionPolygonVolume version {data.get('version_major')}."
            f"{data.get('version_minor')} (Open3D reads 1.0)",
        )
    axis = data.get("orthogonal_axis")
    if not isinstance(axis, str) or axis.lower() not in ("x", "y", "z"):
        raise MVSFormatError(path, f"'orthogonal_axis' must be 'X', 'Y' or 'Z', got {axis!r}")
    axis_min, axis_max = _number(path, data, "axis_min"), _number(path, data, "axis_max")
    polygon = data.get("bounding_polygon")
    try:
        polygon = np.asarray(polygon, dtype=np.float64)
    except (TypeError, ValueError):
        polygon = np.zeros((0,))
    if polygon.ndim != 2 or polygon.shape[1] != 3 or len(polygon) < 3 or not np.isfinite(polygon).all():
        raise MVSFormatError(
            path,
            f"'bounding_polygon' must be a list of >= 3 finite [x, y, z], got {data.get('bounding_polygon')!r:.200}",
        )
    if axis_min > axis_max:
        raise MVSFormatError(path, f"axis_min {axis_min} > axis_max {axis_max}")
    return CropVolume(axis, axis_min, axis_max, polygon)


def _read_lines(path: Path, what: str) -> list[str]:
    try:
        return path.read_text().splitlines()
    except FileNotFoundError:
        raise MVSFormatError(path, f"file does not exist ({what})") from None
    except UnicodeDecodeError:
        raise MVSFormatError(path, f"not a text file ({what})") from None


def _matrix_rows(path: Path, lines: list[str], start: int) -> np.ndarray:
    """Rows ``start .. start + 3`` of ``lines`` as a 4x4 matrix (``start`` 0-based)."""
    rows = []
    for k in range(start, start + 4):
        if k >= len(lines):
            raise MVSFormatError(path, "expected 4 rows of a 4x4 matrix, the file ends", line=k + 1)
        try:
            row = [float(v) for v in lines[k].split()]
        except ValueError:
            raise MVSFormatError(path, f"expected 4 numbers, got {lines[k].strip()!r}", line=k + 1) from None
        if len(row) != 4 or not all(map(math.isfinite, row)):
            raise MVSFormatError(path, f"expected 4 finite numbers, got {lines[k].strip()!r}", line=k + 1)
        rows.append(row)
    return np.array(rows)


def read_alignment(path: str | Path) -> np.ndarray:
    """``<scene>_trans.txt``: a 4x4 affine matrix (4 lines of 4 numbers, last row ``0 0 0 1``)."""
    path = Path(path)
    lines = [line for line in _read_lines(path, "a 4x4 alignment matrix") if line.strip()]
    if len(lines) != 4:
        raise MVSFormatError(path, f"expected a 4x4 matrix (4 lines of 4 numbers), got {len(lines)} non-empty lines")
    matrix = _matrix_rows(path, lines, 0)
    if not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0], rtol=0, atol=1e-9):
        raise MVSFormatError(path, f"the last row of the alignment must be 0 0 0 1, got {matrix[3].tolist()}")
    if abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
        raise MVSFormatError(path, "the alignment's 3x3 part is singular")
    return matrix


def read_log_trajectory(path: str | Path) -> np.ndarray:
    """A ``.log`` trajectory ``(F, 4, 4)``, camera-to-world: per camera a line of 3 integers
    (``id id frame``) then the 4 rows of its pose."""
    path = Path(path)
    lines = _read_lines(path, "a .log camera trajectory")
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines or len(lines) % 5:
        raise MVSFormatError(path, f"a .log trajectory has 5 lines per camera, got {len(lines)} lines")
    poses = []
    for start in range(0, len(lines), 5):
        meta = lines[start].split()
        if len(meta) != 3 or not all(v.lstrip("-").isdigit() for v in meta):
            raise MVSFormatError(
                path, f"expected 3 integers 'id id frame', got {lines[start].strip()!r}", line=start + 1
            )
        poses.append(_matrix_rows(path, lines, start + 1))
    return np.stack(poses)


def align_trajectory(
    world_T_cam: np.ndarray,
    colmap_T_cam: np.ndarray,
    gt_T_colmap: np.ndarray,
    inlier_distance: float = TRAJECTORY_INLIER_DISTANCE,
) -> np.ndarray:
    """``gt_T_world`` ``(4, 4)``: the similarity taking the reconstruction's camera centres onto the COLMAP
    centres mapped to the GT frame (``trajectory_alignment``); poses ``(F, 4, 4)`` correspond by index.

    Least squares on all centres, refitted on those within ``inlier_distance`` (GT units) when at least
    3 are (the toolbox: RANSAC with that distance).
    """
    world_T_cam, colmap_T_cam = np.asarray(world_T_cam, np.float64), np.asarray(colmap_T_cam, np.float64)
    if world_T_cam.shape != colmap_T_cam.shape or world_T_cam.shape[1:] != (4, 4):
        raise ValueError(
            f"trajectories must be (F, 4, 4) with one pose per COLMAP camera, got {world_T_cam.shape} "
            f"and {colmap_T_cam.shape}"
        )
    centres_world = world_T_cam[:, :3, 3]
    centres_gt = transform_points(gt_T_colmap, colmap_T_cam[:, :3, 3])
    gt_T_world = similarity_transform(centres_world, centres_gt)
    inliers = np.linalg.norm(transform_points(gt_T_world, centres_world) - centres_gt, axis=1) < inlier_distance
    if 3 <= inliers.sum() < len(inliers):
        gt_T_world = similarity_transform(centres_world[inliers], centres_gt[inliers])
    return gt_T_world


@dataclass
class TanksDistances:
    """Per-point distances of one evaluation (``EvaluateHisto``), GT frame, GT units."""

    threshold: float  # dTau
    gt_T_world: np.ndarray  # (4, 4) the alignment used (after refinement)
    rec_dist: np.ndarray  # (K,) cropped, downsampled reconstruction -> GT
    gt_dist: np.ndarray  # (L,) cropped, downsampled GT -> reconstruction
    n_input: int  # reconstruction points given
    n_in_crop: int  # of them inside the crop volume (after alignment)
    n_gt: int
    n_gt_in_crop: int


def _resolve_threshold(gt: TanksGroundTruth, threshold: float | None) -> float:
    tau = gt.threshold if threshold is None else threshold
    if tau is None:
        raise ValueError(f"no dTau known for scene {gt.scene!r} (known: {sorted(SCENE_THRESHOLDS)}): pass threshold")
    if not tau > 0:
        raise ValueError(f"threshold must be positive, got {tau}")
    return float(tau)


def _uniform(points: np.ndarray, max_points: int) -> np.ndarray:
    """``crop_and_downsample(..., 'uniform')``: every ``round(n / max)``-th point when over ``max_points``."""
    if len(points) > max_points:
        return points[:: round(len(points) / max_points)]
    return points


def refine_alignment(
    points_world: np.ndarray,
    gt: TanksGroundTruth,
    gt_T_world: np.ndarray,
    threshold: float,
    icp_criteria: Mapping[str, float] | None = None,
) -> np.ndarray:
    """``gt_T_world`` refined by the toolbox's three ICPs (:data:`REFINE_STAGES`), see the module docstring.

    ``icp_criteria``: ``relative_fitness``, ``relative_rmse``, ``max_iteration``; default :data:`ICP_CRITERIA`.
    """
    criteria = dict(ICP_CRITERIA if icp_criteria is None else icp_criteria)
    for stage in REFINE_STAGES:
        points_gt = transform_points(gt_T_world, points_world)
        source = points_gt[gt.crop.contains(points_gt)]
        if stage.voxel is None:
            source, target = _uniform(source, UNIFORM_MAX_POINTS), _uniform(gt.cropped(None), UNIFORM_MAX_POINTS)
        else:
            voxel = stage.voxel * threshold
            source, target = voxel_downsample(source, voxel), gt.cropped(voxel)
        result = icp_point_to_point(source, target, stage.max_distance * threshold, with_scaling=True, **criteria)
        gt_T_world = result.target_T_source @ gt_T_world
    return gt_T_world


def tanks_distances(
    points_world: np.ndarray,
    gt: TanksGroundTruth,
    threshold: float | None = None,
    refine: bool = True,
    world_T_cam: np.ndarray | None = None,
    icp_criteria: Mapping[str, float] | None = None,
    timings: dict[str, float] | None = None,
) -> TanksDistances:
    """Align (and refine) the reconstruction ``(N, 3)`` and compute both directions' distances.

    ``world_T_cam`` ``(F, 4, 4)``: the reconstruction's camera poses, one per camera of
    ``<scene>_COLMAP_SfM.log``, to align by trajectory; without it the reconstruction is taken to be in
    the COLMAP SfM frame. ``icp_criteria``: see :func:`refine_alignment`. ``timings``, if given,
    receives the seconds of ``refine``, ``gt_tree`` (0 once cached), ``precision`` and ``recall``.
    """
    clock = StageClock(timings)
    tau = _resolve_threshold(gt, threshold)
    points_world = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    if not np.isfinite(points_world).all():
        raise ValueError(f"{int((~np.isfinite(points_world)).any(axis=1).sum())} reconstructed points are NaN/inf")
    if world_T_cam is None:
        gt_T_world = gt.gt_T_colmap
    elif gt.colmap_T_cam is None:
        raise ValueError(f"aligning by trajectory needs {gt.scene}_COLMAP_SfM.log, not loaded for {gt.scene!r}")
    else:
        gt_T_world = align_trajectory(world_T_cam, gt.colmap_T_cam, gt.gt_T_colmap)
    if refine:
        gt_T_world = refine_alignment(points_world, gt, gt_T_world, tau, icp_criteria)
    clock("refine")
    voxel = EVAL_VOXEL * tau
    gt_tree = gt.tree(voxel)
    clock("gt_tree")
    points_gt = transform_points(gt_T_world, points_world)
    in_crop = gt.crop.contains(points_gt)
    rec = voxel_downsample(points_gt[in_crop], voxel) if in_crop.any() else np.zeros((0, 3))
    rec_dist = _nearest(gt_tree, rec)
    clock("precision")
    gt_dist = _nearest(kd_tree(rec), gt.cropped(voxel))  # all inf when nothing is left of the reconstruction
    clock("recall")
    return TanksDistances(
        tau, gt_T_world, rec_dist, gt_dist, len(points_world), int(in_crop.sum()), len(gt.points), int(gt.in_crop.sum())
    )


def _nearest(tree: cKDTree, queries: np.ndarray) -> np.ndarray:
    if not tree.n:
        return np.full(len(queries), np.inf)
    if not len(queries):
        return np.zeros(0)
    return tree.query(queries, k=1, workers=-1)[0]


def _prf(distances: TanksDistances, tau: float) -> dict[str, float]:
    rec, gt = distances.rec_dist, distances.gt_dist
    if not len(rec) or not len(gt):  # get_f1_score_histo2: all zero when either side is empty
        return {"precision": 0.0, "recall": 0.0, "fscore": 0.0}
    precision, recall = float(np.mean(rec < tau)), float(np.mean(gt < tau))
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"precision": precision, "recall": recall, "fscore": fscore}


def tanks_scores(distances: TanksDistances, thresholds: Sequence[float] = ()) -> dict[str, float]:
    """``tnt/precision``, ``tnt/recall``, ``tnt/fscore`` at dTau (fractions in [0, 1]), plus counts.

    Each of ``thresholds`` (scores of the same distances at other thresholds) adds
    ``tnt/precision_<t:g>`` etc. Counts: ``n_input``, ``n_in_crop``, ``n_eval`` (after the ``dTau / 2``
    voxel grid), ``n_gt``, ``n_gt_in_crop``, ``n_gt_eval``; ``tnt/threshold`` is dTau.
    """
    result = {f"tnt/{name}": value for name, value in _prf(distances, distances.threshold).items()}
    for tau in thresholds:
        result.update({f"tnt/{name}_{tau:g}": value for name, value in _prf(distances, tau).items()})
    result.update(
        {
            "tnt/threshold": distances.threshold,
            "tnt/n_input": distances.n_input,
            "tnt/n_in_crop": distances.n_in_crop,
            "tnt/n_eval": len(distances.rec_dist),
            "tnt/n_gt": distances.n_gt,
            "tnt/n_gt_in_crop": distances.n_gt_in_crop,
            "tnt/n_gt_eval": len(distances.gt_dist),
        }
    )
    return result


def precision_recall_curve(distances: TanksDistances, stretch: float = CURVE_STRETCH) -> dict[str, np.ndarray]:
    """The toolbox's cumulative curves: ``edges`` (bins of ``dTau / 100`` from 0 to below ``stretch * dTau``)
    and ``precision`` / ``recall`` (one per bin: the fraction of distances below the bin's right edge,
    ``np.histogram`` bins, the last one closed). Empty clouds give the toolbox's ``[0]`` arrays."""
    tau = distances.threshold
    if not len(distances.rec_dist) or not len(distances.gt_dist):
        zero = np.zeros(1)
        return {"edges": zero, "precision": zero, "recall": zero}
    bins = np.arange(0, tau * stretch, tau / 100)
    curves = {}
    for name, dist in (("precision", distances.rec_dist), ("recall", distances.gt_dist)):
        hist, edges = np.histogram(dist, bins)
        curves[name] = np.cumsum(hist).astype(float) / len(dist)
    return {"edges": edges, **curves}


def evaluate_tanks_cloud(
    points_world: np.ndarray,
    gt: TanksGroundTruth,
    threshold: float | None = None,
    refine: bool = True,
    world_T_cam: np.ndarray | None = None,
    thresholds: Sequence[float] = (),
    icp_criteria: Mapping[str, float] | None = None,
) -> dict[str, float]:
    """Score a reconstruction ``(N, 3)`` (its world frame, metres) with the Tanks and Temples protocol.

    ``threshold``: dTau, default the scene's (:data:`SCENE_THRESHOLDS`). ``refine=False`` skips the ICP
    refinement (the alignment alone). ``world_T_cam``: see :func:`tanks_distances`. ``thresholds``:
    extra thresholds scored on the same distances. ``icp_criteria``: see :func:`refine_alignment`. See
    the module docstring for the exact semantics.
    """
    distances = tanks_distances(points_world, gt, threshold, refine, world_T_cam, icp_criteria)
    return tanks_scores(distances, thresholds)
