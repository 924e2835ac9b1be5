"""Tanks and Temples evaluation (official toolbox protocol) against analytic answers.

The ground truth of the scene "Barn" (dTau 0.01 m) is a 51 x 51 grid of spacing 0.02 on a bumpy
height field over ``[-0.5, 0.5]^2``; the crop volume is the square ``|x|, |y| <= 0.6`` extruded over
``z in [-1, 1]``. The grid spacing exceeds the evaluation voxel (dTau / 2), so the voxel grid keeps
every point as it is and a shifted point's nearest GT point is its own original. The files are
written into ``tmp_path`` in the official formats and read back with :func:`load_tanks_ground_truth`.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from mvsself.eval.tanks import (
    ICP_CRITERIA_INTENDED,
    SCENE_THRESHOLDS,
    TanksGroundTruth,
    _uniform,
    align_trajectory,
    evaluate_tanks_cloud,
    load_tanks_ground_truth,
    precision_recall_curve,
    read_log_trajectory,
    tanks_distances,
    tanks_scores,
)
from mvsself.io.errors import MVSFormatError
from mvsself.io.ply import PointCloud, write_ply
from mvsself.recon.registration import transform_points

from support import write_log

SCENE = "Barn"
TAU = 0.01
SQUARE = [[-0.6, -0.6, 0.0], [0.6, -0.6, 0.0], [0.6, 0.6, 0.0], [-0.6, 0.6, 0.0]]
N = 51 * 51


def _surface() -> np.ndarray:
    x, y = np.meshgrid(np.linspace(-0.5, 0.5, 51), np.linspace(-0.5, 0.5, 51), indexing="ij")
    z = 0.1 * np.sin(2 * np.pi * x) * np.cos(3 * np.pi * y) + 0.05 * np.cos(5 * x + 1)
    # float32 values, as the PLY file stores them: the loaded GT equals this array exactly.
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1).astype(np.float32).astype(np.float64)


def _rotation(axis, degrees: float) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.deg2rad(degrees)
    return np.eye(3) + np.sin(a) * skew + (1 - np.cos(a)) * skew @ skew


def _similarity(scale: float, axis, degrees: float, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = scale * _rotation(axis, degrees)
    T[:3, 3] = t
    return T


def _crop_json(polygon=SQUARE, axis="Z", axis_min=-1.0, axis_max=1.0) -> dict:
    return {
        "axis_max": axis_max,
        "axis_min": axis_min,
        "bounding_polygon": polygon,
        "class_name": "SelectionPolygonVolume",
        "orthogonal_axis": axis,
        "version_major": 1,
        "version_minor": 0,
    }


def _write_matrix(path, matrix: np.ndarray) -> None:
    path.write_text("\n".join(" ".join(f"{v:.17g}" for v in row) for row in matrix) + "\n")


def _write_scene(folder, points_gt, gt_T_colmap=None, crop=None, colmap_T_cam=None, scene=SCENE) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    write_ply(folder / f"{scene}.ply", PointCloud(np.asarray(points_gt, np.float32)))
    (folder / f"{scene}.json").write_text(json.dumps(crop or _crop_json(), indent=4))
    _write_matrix(folder / f"{scene}_trans.txt", np.eye(4) if gt_T_colmap is None else gt_T_colmap)
    if colmap_T_cam is not None:
        write_log(folder / f"{scene}_COLMAP_SfM.log", colmap_T_cam)


@pytest.fixture
def gt(tmp_path) -> TanksGroundTruth:
    _write_scene(tmp_path, _surface())
    return load_tanks_ground_truth(tmp_path, SCENE)


def test_scene_thresholds_are_the_toolboxs():
    assert SCENE_THRESHOLDS == {
        "Barn": 0.01,
        "Caterpillar": 0.005,
        "Church": 0.025,
        "Courthouse": 0.025,
        "Ignatius": 0.003,
        "Meetingroom": 0.01,
        "Truck": 0.005,
    }


def test_cloud_against_itself_scores_one(gt):
    assert gt.threshold == TAU and gt.points.shape == (N, 3) and gt.colmap_T_cam is None
    for refine in (False, True):
        scores = evaluate_tanks_cloud(gt.points, gt, refine=refine)
        assert scores["tnt/precision"] == scores["tnt/recall"] == scores["tnt/fscore"] == 1.0
        assert scores["tnt/threshold"] == TAU
        counts = ("n_input", "n_in_crop", "n_eval", "n_gt", "n_gt_in_crop", "n_gt_eval")
        assert all(scores[f"tnt/{name}"] == N for name in counts)
    timings = {}
    distances = tanks_distances(gt.points, gt, refine=False, timings=timings)
    assert sorted(timings) == ["gt_tree", "precision", "recall", "refine"]
    assert (distances.gt_T_world == np.eye(4)).all() and distances.rec_dist.max() == distances.gt_dist.max() == 0.0
    assert gt.tree(0.5 * TAU) is gt.tree(0.5 * TAU)  # built once, reused by every evaluation


def test_copy_shifted_beyond_tau_scores_zero_and_icp_recovers_a_misalignment(gt):
    shifted = gt.points + np.array([0.0, 0.0, 1.5 * TAU])
    scores = evaluate_tanks_cloud(shifted, gt, refine=False)
    assert scores["tnt/precision"] == scores["tnt/recall"] == scores["tnt/fscore"] == 0.0
    # A 1 degree rotation and a 1.6 cm translation: the points move by 0.9 to 2.4 cm (dTau is 1 cm).
    gt_T_misaligned = _similarity(1.0, [1, 2, 3], 1.0, [0.008, -0.006, 0.012])
    misaligned = transform_points(gt_T_misaligned, gt.points)
    assert np.median(np.linalg.norm(misaligned - gt.points, axis=1)) > 1.5 * TAU
    assert evaluate_tanks_cloud(misaligned, gt, refine=False)["tnt/fscore"] < 0.1
    distances = tanks_distances(misaligned, gt)
    scores = tanks_scores(distances)
    assert scores["tnt/precision"] == scores["tnt/recall"] == scores["tnt/fscore"] == 1.0
    # The toolbox's effective ICP criterion stops each stage after one update here (the fitness is 1
    # throughout): 4 mm remain, under dTau. The criterion it meant converges to the exact answer.
    residual = np.linalg.norm(transform_points(distances.gt_T_world, misaligned) - gt.points, axis=1)
    assert 0.1 * TAU < residual.max() < 0.5 * TAU
    converged = tanks_distances(misaligned, gt, icp_criteria=ICP_CRITERIA_INTENDED)
    assert np.allclose(converged.gt_T_world @ gt_T_misaligned, np.eye(4), rtol=0, atol=1e-9)


def test_a_known_fraction_moved_far_gives_that_precision_and_recall(gt):
    moved = gt.points.copy()
    moved[::4, 2] += 0.5  # 651 of 2601 points half a metre up, still inside the crop volume
    n_moved = len(moved[::4])
    scores = evaluate_tanks_cloud(moved, gt, refine=False)
    expected = (N - n_moved) / N
    assert scores["tnt/precision"] == expected and scores["tnt/recall"] == expected
    assert scores["tnt/fscore"] == pytest.approx(expected)
    assert scores["tnt/n_eval"] == N


def test_points_outside_the_crop_volume_are_excluded(tmp_path):
    outside = np.array(
        [
            [0.0, 0.0, 1.5],  # above axis_max
            [0.0, 0.0, -1.01],  # below axis_min
            [0.61, 0.0, 0.0],  # beside the polygon
            [0.0, -0.7, 0.0],
            [5.0, 5.0, 0.0],
        ]
    )
    boundary = np.array([[0.3, 0.3, 1.0], [0.3, 0.3, -1.0]])  # axis_min / axis_max are inclusive
    _write_scene(tmp_path, np.concatenate([_surface(), outside, boundary]))
    gt = load_tanks_ground_truth(tmp_path, SCENE)
    assert gt.in_crop.sum() == N + len(boundary)
    rec = np.concatenate([_surface(), outside, outside + np.array([0.0, 0.0, 0.001]), boundary])
    scores = evaluate_tanks_cloud(rec, gt, refine=False)
    assert scores["tnt/n_input"] == N + 2 * len(outside) + len(boundary)
    assert scores["tnt/n_in_crop"] == scores["tnt/n_eval"] == N + len(boundary)
    assert scores["tnt/n_gt"] == N + len(outside) + len(boundary)
    assert scores["tnt/n_gt_in_crop"] == scores["tnt/n_gt_eval"] == N + len(boundary)
    assert scores["tnt/precision"] == scores["tnt/recall"] == 1.0
    # Without the boundary points the two GT points on the volume's faces miss: recall counts them.
    assert evaluate_tanks_cloud(rec[:N], gt, refine=False)["tnt/recall"] == N / (N + len(boundary))


def test_the_alignment_matrix_is_applied(tmp_path):
    # The reconstruction lives in a "COLMAP" frame: scaled by 2, rotated, translated away from the GT.
    gt_T_colmap = _similarity(0.5, [0, 1, 1], 30.0, [1.0, -2.0, 0.5])
    points_colmap = transform_points(np.linalg.inv(gt_T_colmap), _surface())
    _write_scene(tmp_path / "aligned", _surface(), gt_T_colmap=gt_T_colmap)
    gt = load_tanks_ground_truth(tmp_path / "aligned", SCENE)
    assert np.allclose(gt.gt_T_colmap, gt_T_colmap, rtol=0, atol=1e-15)
    for refine in (False, True):
        scores = evaluate_tanks_cloud(points_colmap, gt, refine=refine)
        assert scores["tnt/precision"] == scores["tnt/recall"] == scores["tnt/fscore"] == 1.0
    _write_scene(tmp_path / "identity", _surface())
    unaligned = evaluate_tanks_cloud(points_colmap, load_tanks_ground_truth(tmp_path / "identity", SCENE), refine=False)
    assert unaligned["tnt/fscore"] == 0.0


def test_trajectory_alignment(tmp_path):
    gt_T_colmap = _similarity(0.5, [1, 0, 0], 20.0, [0.0, 1.0, 0.0])
    rng = np.random.default_rng(0)
    colmap_T_cam = np.tile(np.eye(4), (12, 1, 1))
    colmap_T_cam[:, :3, :3] = [_rotation(rng.normal(size=3), rng.uniform(0, 90)) for _ in range(12)]
    colmap_T_cam[:, :3, 3] = rng.uniform(-3, 3, (12, 3))
    _write_scene(tmp_path, _surface(), gt_T_colmap=gt_T_colmap, colmap_T_cam=colmap_T_cam)
    gt = load_tanks_ground_truth(tmp_path, SCENE)
    assert np.allclose(gt.colmap_T_cam, colmap_T_cam, rtol=0, atol=1e-15)
    # Our own reconstruction frame differs from COLMAP's by a similarity; cameras move with it.
    world_T_colmap = _similarity(3.0, [1, 1, 0], -50.0, [4.0, 0.0, -1.0])
    world_T_cam = world_T_colmap @ colmap_T_cam
    world_T_cam[3, :3, 3] += 5.0  # one camera with a bad pose: an outlier the refit leaves out
    gt_T_world = gt_T_colmap @ np.linalg.inv(world_T_colmap)
    assert np.allclose(align_trajectory(world_T_cam, gt.colmap_T_cam, gt.gt_T_colmap), gt_T_world, atol=1e-9)
    points_world = transform_points(np.linalg.inv(gt_T_world), _surface())
    scores = evaluate_tanks_cloud(points_world, gt, refine=False, world_T_cam=world_T_cam)
    assert scores["tnt/precision"] == scores["tnt/recall"] == 1.0
    assert evaluate_tanks_cloud(points_world, gt, refine=False)["tnt/fscore"] < 0.01  # trans.txt alone is wrong
    with pytest.raises(ValueError, match="one pose per COLMAP camera"):
        evaluate_tanks_cloud(points_world, gt, world_T_cam=world_T_cam[:5])


def test_threshold_is_strict_less_than(tmp_path):
    # A flat grid with binary-exact coordinates, shifted by exactly tau: every distance is exactly tau.
    tau = 1.0 / 64
    x, y = np.meshgrid(np.arange(16) / 32, np.arange(16) / 32, indexing="ij")
    flat = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    _write_scene(tmp_path, flat, scene="Flat")
    gt = load_tanks_ground_truth(tmp_path, "Flat")
    assert gt.threshold is None
    with pytest.raises(ValueError, match="no dTau known for scene 'Flat'"):
        evaluate_tanks_cloud(flat, gt)
    shifted = flat + np.array([0.0, 0.0, tau])
    distances = tanks_distances(shifted, gt, threshold=tau, refine=False)
    assert (distances.rec_dist == tau).all() and (distances.gt_dist == tau).all()
    above = float(np.nextafter(tau, 1.0))
    scores = tanks_scores(distances, thresholds=(above,))
    assert scores["tnt/precision"] == scores["tnt/recall"] == scores["tnt/fscore"] == 0.0  # d = tau misses
    assert scores[f"tnt/precision_{above:g}"] == scores[f"tnt/recall_{above:g}"] == 1.0
    # An explicit threshold overrides the scene's dTau.
    assert evaluate_tanks_cloud(shifted, gt, threshold=2 * tau, refine=False)["tnt/fscore"] == 1.0


def test_precision_recall_curve_uses_the_toolboxs_bins(gt):
    shifted = gt.points + np.array([0.0, 0.0, 0.305 * TAU])
    curve = precision_recall_curve(tanks_distances(shifted, gt, refine=False))
    assert len(curve["edges"]) == 500 and curve["edges"][1] == pytest.approx(TAU / 100)  # up to 5 dTau
    assert len(curve["precision"]) == len(curve["recall"]) == 499
    # Every distance is 0.305 dTau: in the bin [0.30, 0.31) dTau, the 31st.
    assert (curve["precision"][:30] == 0).all() and (curve["precision"][30:] == 1).all()
    assert (curve["recall"] == curve["precision"]).all()


def test_uniform_subsample_of_the_last_icp_keeps_every_kth_point():
    points = np.arange(30.0).reshape(10, 3)
    assert (_uniform(points, 10) == points).all()  # at most max_points: all of them
    assert (_uniform(points, 4) == points[::2]).all()  # round(10 / 4) = 2 (Python rounds half to even)
    assert (_uniform(points, 3) == points[::3]).all()


def test_empty_reconstruction(gt):
    for points in (np.zeros((0, 3)), np.array([[10.0, 10.0, 10.0]])):  # none given / none inside the volume
        scores = evaluate_tanks_cloud(points, gt)
        assert scores["tnt/precision"] == scores["tnt/recall"] == scores["tnt/fscore"] == 0.0
        assert scores["tnt/n_eval"] == 0 and scores["tnt/n_gt_eval"] == N
        curve = precision_recall_curve(tanks_distances(points, gt))
        assert curve["precision"].tolist() == [0.0]
    with pytest.raises(ValueError, match="NaN"):
        evaluate_tanks_cloud(np.array([[0.0, np.nan, 0.0]]), gt)


def test_scene_folder_or_its_parent(tmp_path):
    _write_scene(tmp_path / SCENE, _surface())
    assert load_tanks_ground_truth(tmp_path, SCENE).points.shape == (N, 3)


@pytest.mark.parametrize("name", [f"{SCENE}.ply", f"{SCENE}.json", f"{SCENE}_trans.txt"])
def test_missing_files_are_named(tmp_path, name):
    _write_scene(tmp_path, _surface())
    (tmp_path / name).unlink()
    with pytest.raises(MVSFormatError, match=f"{name}: file does not exist") as error:
        load_tanks_ground_truth(tmp_path, SCENE)
    assert error.value.path == tmp_path / name


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n", "expected a 4x4 matrix"),
        ("1 0 0\n0 1 0\n0 0 1\n0 0 0\n", "line 1: expected 4 finite numbers"),
        ("1 0 0 0\n0 1 x 0\n0 0 1 0\n0 0 0 1\n", "line 2: expected 4 numbers"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", "last row of the alignment must be 0 0 0 1"),
        ("1 0 0 0\n0 1 0 0\n0 0 0 0\n0 0 0 1\n", "singular"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 nan\n0 0 0 1\n", "line 3: expected 4 finite numbers"),
    ],
)
def test_malformed_alignment(tmp_path, text, message):
    _write_scene(tmp_path, _surface())
    (tmp_path / f"{SCENE}_trans.txt").write_text(text)
    with pytest.raises(MVSFormatError, match=f"{SCENE}_trans.txt.*{message}"):
        load_tanks_ground_truth(tmp_path, SCENE)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not JSON"),
        ("[1, 2]", "class_name 'SelectionPolygonVolume'"),
        (json.dumps({**_crop_json(), "class_name": "PointCloud"}), "class_name 'SelectionPolygonVolume', got 'Point"),
        (json.dumps({**_crop_json(), "version_major": 2}), "unsupported SelectionPolygonVolume version 2.0"),
        (json.dumps(_crop_json(axis="W")), "'orthogonal_axis' must be 'X', 'Y' or 'Z'"),
        (json.dumps({k: v for k, v in _crop_json().items() if k != "axis_min"}), "'axis_min' must be a finite number"),
        (json.dumps(_crop_json(axis_max="1")), "'axis_max' must be a finite number"),
        (json.dumps(_crop_json(polygon=SQUARE[:2])), "'bounding_polygon' must be a list of >= 3"),
        (json.dumps(_crop_json(polygon=[[0, 0], [1, 0], [1, 1]])), "'bounding_polygon' must be a list of >= 3"),
        (json.dumps(_crop_json(axis_min=2.0)), "axis_min 2.0 > axis_max 1.0"),
    ],
)
def test_malformed_crop_volume(tmp_path, content, message):
    _write_scene(tmp_path, _surface())
    (tmp_path / f"{SCENE}.json").write_text(content)
    with pytest.raises(MVSFormatError, match=f"{SCENE}.json: .*{message}"):
        load_tanks_ground_truth(tmp_path, SCENE)


def test_malformed_trajectory_and_ply(tmp_path):
    _write_scene(tmp_path, _surface(), colmap_T_cam=np.tile(np.eye(4), (2, 1, 1)))
    log = tmp_path / f"{SCENE}_COLMAP_SfM.log"
    assert read_log_trajectory(log).shape == (2, 4, 4)
    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines[:-1]))
    with pytest.raises(MVSFormatError, match=r"_COLMAP_SfM\.log: a \.log trajectory has 5 lines per camera, got 9"):
        load_tanks_ground_truth(tmp_path, SCENE)
    log.write_text("\n".join(["0 0", *lines[1:]]))
    with pytest.raises(MVSFormatError, match=r"_COLMAP_SfM\.log, line 1: expected 3 integers"):
        load_tanks_ground_truth(tmp_path, SCENE)
    log.write_text("\n".join([*lines[:7], "0 0 1", *lines[8:]]))
    with pytest.raises(MVSFormatError, match=r"_COLMAP_SfM\.log, line 8: expected 4 finite numbers"):
        load_tanks_ground_truth(tmp_path, SCENE)
    log.unlink()
    (tmp_path / f"{SCENE}.ply").write_bytes(b"not a ply")
    with pytest.raises(MVSFormatError, match=f"{SCENE}.ply: not a PLY file"):
        load_tanks_ground_truth(tmp_path, SCENE)
