"""Tanks and Temples ground truth goes through the same evaluation path as DTU's: data.eval_root
attaches it to the scans, evaluate_model fuses each scan and scores it with eval/tanks.py."""

import json
import shutil

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from mvsself.data import TanksDataModule
from mvsself.data.layouts import DTUTrainingLayout, parse_dtu_training_scan
from mvsself.io import read_ply
from mvsself.tasks.evaluate import evaluate_model

from support import CONF, OracleNet, copy_as_test_layout, write_log


def _ground_truth(tiny_synthetic, folder, shift=0.0):
    """The synthetic scan's surface points as T&T ground truth, in a crop box around all of them."""
    root, _ = tiny_synthetic
    points = read_ply(DTUTrainingLayout().path(root, "points", "scan1")).points
    folder.mkdir(parents=True)
    shutil.copy(DTUTrainingLayout().path(root, "points", "scan1"), folder / "scan1.ply")
    low, high = points.min(0) - 50, points.max(0) + 50
    polygon = [[low[0], low[1], 0], [high[0], low[1], 0], [high[0], high[1], 0], [low[0], high[1], 0]]
    crop = {"class_name": "SelectionPolygonVolume", "orthogonal_axis": "Z", "axis_min": low[2], "axis_max": high[2]}
    crop |= {"bounding_polygon": polygon, "version_major": 1, "version_minor": 0}
    (folder / "scan1.json").write_text(json.dumps(crop))
    gt_T_world = np.eye(4)
    gt_T_world[0, 3] = shift
    (folder / "scan1_trans.txt").write_text("\n".join(" ".join(map(str, row)) for row in gt_T_world))


def _tanks_scan(layout_root, gt_root) -> TanksDataModule:
    """The test-layout copy of the tiny scan as the test split of T&T data, with its ground truth folder."""
    common = dict(
        n_src_views={"train": 2, "val": 2, "test": 2}, depth_source={s: "none" for s in ("train", "val", "test")}
    )
    return TanksDataModule(str(layout_root), {"test": ["scan1"]}, eval_root=str(gt_root), **common)


def _oracle_metrics(tiny_synthetic, datamodule, out_dir) -> dict:
    """``evaluate_model`` of the exact depths of the tiny scan at dTau 2."""
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", ["eval.tanks_threshold=2.0", "eval.cloud_views=[]"])
    root, _ = tiny_synthetic
    return evaluate_model(cfg, OracleNet(parse_dtu_training_scan(root, 1, lights=[0])), datamodule, out_dir, "oracle")


@pytest.mark.parametrize(("shift", "good"), [(0.0, True), (1000.0, False)])
def test_fused_oracle_depths_score_against_tanks_ground_truth(tiny_synthetic, tmp_path, shift, good):
    layout_root = copy_as_test_layout(tiny_synthetic, tmp_path / "tanks")
    _ground_truth(tiny_synthetic, tmp_path / "gt" / "scan1", shift)
    dm = _tanks_scan(layout_root, tmp_path / "gt")
    assert dm.scenes("test")[0].eval_gt.tanks == tmp_path / "gt" / "scan1"
    metrics = _oracle_metrics(tiny_synthetic, dm, tmp_path / "eval")
    assert metrics["tnt/threshold"] == 2.0
    if good:  # exact depths lie on the surface; the views see only part of it
        assert metrics["tnt/precision"] > 0.95 and 0.2 < metrics["tnt/recall"] < 1
    else:  # an alignment 1000 units off, beyond the refinement's reach (80 dTau): nothing matches
        assert metrics["tnt/precision"] == 0 and metrics["tnt/fscore"] == 0
    assert 0 < metrics["gt_free/consistent"] <= 1 and metrics["gt_free/mask_inside"] == 1.0


def test_a_scan_with_its_own_trajectory_is_aligned_by_it(tiny_synthetic, tmp_path):
    """Ground truth whose COLMAP frame is 1000 units off the scan's: ``_trans.txt`` alone matches nothing (the
    test above); with the scan's ``scan1.log`` and the ground truth's ``scan1_COLMAP_SfM.log`` the trajectory
    alignment finds the scan's frame and the oracle's cloud scores as in the aligned case."""
    from mvsself.io import read_cam_file, read_pair_file

    layout_root = copy_as_test_layout(tiny_synthetic, tmp_path / "tanks")
    gt_dir = tmp_path / "gt" / "scan1"
    _ground_truth(tiny_synthetic, gt_dir, shift=1000.0)
    gt_T_colmap = np.loadtxt(gt_dir / "scan1_trans.txt")
    views = sorted(read_pair_file(layout_root / "scan1" / "pair.txt"))
    world_T_cam = np.stack(
        [np.linalg.inv(read_cam_file(layout_root / f"scan1/cams/{v:08d}_cam.txt").cam_T_world) for v in views]
    )
    colmap_T_cam = np.linalg.inv(gt_T_colmap) @ world_T_cam  # the same cameras in the toolbox's COLMAP frame
    write_log(layout_root / "scan1" / "scan1.log", world_T_cam)
    write_log(gt_dir / "scan1_COLMAP_SfM.log", colmap_T_cam)
    dm = _tanks_scan(layout_root, tmp_path / "gt")
    assert dm.scenes("test")[0].eval_gt.trajectory == layout_root / "scan1" / "scan1.log"
    metrics = _oracle_metrics(tiny_synthetic, dm, tmp_path / "eval")
    assert metrics["tnt/precision"] > 0.95 and 0.2 < metrics["tnt/recall"] < 1
