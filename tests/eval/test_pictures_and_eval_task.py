"""Pictures (known colours at known values) and task=eval on a checkpoint."""

import json

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from mvsself.eval.pictures import depth_picture, error_picture
from mvsself.io import read_image, read_pfm
from mvsself.models import CVPMVSNet
from mvsself.tasks import run_task

from support import CONF, generator_overrides


def test_pictures_mark_missing_values_black_and_order_values():
    depth = np.array([[0.0, 500.0, 600.0, 700.0]], np.float32)
    picture = depth_picture(depth, (500.0, 700.0))
    assert picture.shape == (1, 4, 3) and (picture[0, 0] == 0).all()
    assert not np.allclose(picture[0, 1], picture[0, 3])  # near and far differ
    error = error_picture(depth, np.array([[600.0, 0.0, 601.0, 710.0]], np.float32), max_error=10)
    assert (error[0, :2] == 0).all()  # no depth or no ground truth
    assert error[0, 3].sum() > error[0, 2].sum()  # a larger error is brighter (inferno)


def test_cloud_pictures_keep_the_nearest_point_of_each_pixel_whatever_the_chunk():
    from mvsself.eval.pictures import cloud_picture

    K = np.array([[10.0, 0, 2], [0, 10, 2], [0, 0, 1]])
    # (0, 0, z) projects to pixel (2, 2), (2, 0, 30) to (2, 3); with radius 1 each covers its 3x3 neighbours
    points = np.array([[0, 0, 50.0], [0, 0, 20], [0, 0, 20], [0, 0, -5], [2, 0, 30]])
    colors = np.array([[10, 0, 0], [30, 0, 0], [40, 0, 0], [50, 0, 0], [60, 0, 0]], np.uint8)
    pictures = [cloud_picture(points, colors, K, np.eye(4), (6, 5), 1, chunk=c) for c in (1, 2, 100)]
    for picture in pictures[1:]:
        np.testing.assert_array_equal(picture, pictures[0])
    red = np.rint(pictures[0][..., 0] * 255).astype(int)
    # the nearest point wins, of two equally near the first; the point behind the camera is not drawn
    assert red[2, 2] == red[2, 3] == red[1, 1] == 30
    assert red[2, 4] == red[3, 4] == 60  # reached by the z-30 point alone
    assert (red[:, 0] == 0).all() and (red[0] == 0).all() and (red[:, 5] == 0).all()


def _eval_config(tiny_synthetic, tmp_path, *overrides):
    root, generator = tiny_synthetic
    torch.manual_seed(0)
    ckpt = tmp_path / "net.ckpt"
    torch.save({"state_dict": CVPMVSNet(n_planes=16).state_dict()}, ckpt)
    with initialize_config_dir(str(CONF), version_base="1.3"):
        data = [f"data.root={root}", *generator_overrides(generator)]
        return compose("config", ["task=eval", f"ckpt={ckpt}", *data, "model.n_planes=16", *overrides])


def test_eval_task_scores_a_checkpoint_and_writes_maps_clouds_and_report(tiny_synthetic, tmp_path):
    cfg = _eval_config(tiny_synthetic, tmp_path)
    run_dir = tmp_path / "run"
    metrics = run_task(cfg, run_dir)
    saved = json.loads((run_dir / "metrics.json").read_text())
    assert saved["depth/abs_err"] == pytest.approx(metrics["depth/abs_err"]) and saved["depth/abs_err"] > 0
    assert "pcd/overall" in saved and 0 <= saved["pcd/fscore"] <= 1
    maps = run_dir / "eval" / "maps" / "scan2"
    depth = read_pfm(maps / "00000000_depth.pfm")
    assert depth.shape == (96, 128) and (depth > 0).all()
    assert read_image(maps / "00000000_error.png").shape == (96, 128, 3)
    assert (run_dir / "eval" / "scan2.ply").is_file()
    assert 0 < saved["gt_free/consistent"] <= 1 and 0 < saved["gt_free/photo_err"] < 1
    assert read_image(run_dir / "eval" / "scan2_cloud_00000000.png").shape == (96, 2 * 128, 3)
    report = (run_dir / "report.md").read_text()
    assert "| eval |" in report and "## Without ground truth" in report and "scan2_cloud_00000000.png" in report
    assert "## Depth maps" in report and "(eval/maps/scan2/00000000_depth.png)" in report
    assert "Pseudo labels per round" not in report  # no round was made: no empty table
    # the unseen scene (eval.unseen): the generator's geometry with photographs as textures, scored as the test scans
    assert saved["unseen/test/depth/abs_err"] > 0 and "unseen/pcd/overall" in saved
    assert "unseen/test/regions/objects/median_bias" in saved and "## Unseen scene" in report
    assert (run_dir / "eval" / "unseen" / "scan11.ply").is_file()


def test_eval_shift_moves_every_test_depth_by_the_scans_one_shift(tiny_synthetic, tmp_path):
    plain = run_task(_eval_config(tiny_synthetic, tmp_path, "eval.shift=false"), tmp_path / "plain")
    shifted = run_task(_eval_config(tiny_synthetic, tmp_path, "eval.shift=true"), tmp_path / "shifted")
    delta = shifted["test/scan2/gt_free/shift"]
    assert "test/scan2/gt_free/shift" not in plain and delta != 0 and shifted["gt_free/shift"] == delta
    for v in range(2):
        before = read_pfm(tmp_path / "plain" / "eval" / "maps" / "scan2" / f"{v:08d}_depth.pfm")
        after = read_pfm(tmp_path / "shifted" / "eval" / "maps" / "scan2" / f"{v:08d}_depth.pfm")
        np.testing.assert_allclose(after[before > 0], before[before > 0] + np.float32(delta), rtol=0, atol=1e-3)
    assert shifted["depth/abs_err"] == plain["depth/abs_err"]  # the held-out views are the network's own


def test_eval_needs_a_checkpoint(tmp_path):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", ["task=eval"])
    with pytest.raises(ValueError, match="give ckpt=PATH"):
        run_task(cfg, tmp_path)


def test_eval_image_size_tests_at_another_size(tiny_synthetic, tmp_path):
    root, generator = tiny_synthetic
    ckpt = tmp_path / "net.ckpt"
    torch.save({"state_dict": CVPMVSNet(n_planes=16).state_dict()}, ckpt)
    with initialize_config_dir(str(CONF), version_base="1.3"):
        overrides = ["task=eval", f"ckpt={ckpt}", f"data.root={root}", *generator_overrides(generator)]
        cfg = compose("config", [*overrides, "model.n_planes=16", "eval.image_size=[64,48]"])
    run_task(cfg, tmp_path / "run")
    maps = tmp_path / "run" / "eval" / "maps" / "scan2"
    assert read_pfm(maps / "00000000_depth.pfm").shape == (48, 64)  # the default test size is 128x96
    assert read_image(tmp_path / "run" / "eval" / "scan2_cloud_00000000.png").shape == (48, 2 * 64, 3)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_eval_runs_on_the_gpu_when_the_trainer_does_and_scores_as_on_the_cpu(tiny_synthetic, tmp_path, monkeypatch):
    from mvsself.tasks import evaluate

    root, generator = tiny_synthetic
    torch.manual_seed(0)
    ckpt = tmp_path / "net.ckpt"
    torch.save({"state_dict": CVPMVSNet(n_planes=16).state_dict()}, ckpt)
    devices, predict = [], evaluate.predict_depths

    def recording(net, *args, **kwargs):
        devices.append(next(net.parameters()).device.type)
        return predict(net, *args, **kwargs)

    monkeypatch.setattr(evaluate, "predict_depths", recording)
    scores = {}
    for trainer in ("cpu", "gpu"):
        overrides = ["task=eval", f"trainer={trainer}", f"ckpt={ckpt}", f"data.root={root}", "model.n_planes=16"]
        with initialize_config_dir(str(CONF), version_base="1.3"):
            cfg = compose("config", [*overrides, *generator_overrides(generator), "eval.autocast=off"])
        scores[trainer] = run_task(cfg, tmp_path / trainer)
    assert devices == ["cpu", "cuda"]
    for key in ("depth/abs_err", "test/depth/abs_err"):
        assert scores["gpu"][key] == pytest.approx(scores["cpu"][key], rel=1e-2), key


def test_the_round_table_shows_the_labels_shift_only_where_a_round_was_shifted():
    from mvsself.eval.report import _pseudo_table

    round_1 = {"pseudo/iter1/coverage": 0.84, "pseudo/iter1/median_bias": -0.07, "pseudo/iter1/model_median_bias": -0.8}
    plain = _pseudo_table(round_1, 1, (2.0,))
    assert plain[-3] == "| round | coverage | label bias | model bias |" and plain[-1].endswith("| -0.070 | -0.800 |")
    shifted = _pseudo_table({**round_1, "pseudo/iter1/shift_mean": 0.72}, 1, (2.0,))
    assert shifted[-3].endswith("| label bias | model bias | labels' shift |")
    assert shifted[-1].endswith("| -0.070 | -0.800 | 0.720 |")


def test_a_stage_without_pictures_here_gets_no_empty_heading(tmp_path):
    from mvsself.eval.report import _pictures
    from mvsself.io import write_image

    (tmp_path / "eval" / "labels").mkdir(parents=True)
    write_image(tmp_path / "eval" / "labels" / "scan5_cloud_00000000.png", np.zeros((4, 8, 3), np.float32))
    folders = {"labels": tmp_path / "eval" / "labels", "unsup": tmp_path / "eval" / "unsup"}  # unsup: compared
    lines = _pictures(tmp_path, folders)
    assert "**labels**" in lines and "**unsup**" not in lines
    assert "![labels scan5_cloud_00000000](eval/labels/scan5_cloud_00000000.png)" in lines
    assert _pictures(tmp_path, {"unsup": folders["unsup"]}) == []


def test_the_unseen_scene_is_the_datas_generator_with_photographs_inferred_at_the_datas_levels(
    tiny_synthetic, tmp_path
):
    from mvsself.tasks.building import build_datamodule, build_unseen_datamodule

    cfg = _eval_config(tiny_synthetic, tmp_path)
    data = build_datamodule(cfg)
    unseen = build_unseen_datamodule(cfg, data.training_size())
    assert unseen.generator.texture_photos and unseen.generator.supersample == 2
    assert unseen.generator.image_size == data.generator.image_size and unseen.generator.seed == data.generator.seed
    assert unseen.generator.train_scans == [] and unseen.generator.test_scans == [11]
    # no training split of its own: its test views take as many levels as the data's (a larger image, more levels)
    assert unseen.training_size() == data.training_size() == tuple(data.generator.image_size)
    assert build_unseen_datamodule(_eval_config(tiny_synthetic, tmp_path, "eval.unseen.scans=[]"), (64, 48)) is None
