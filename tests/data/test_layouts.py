import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch

from mvsself.data import (
    DTUTrainingLayout,
    MVSDataset,
    parse_dtu_training_scan,
    parse_test_layout_scene,
    read_scan_list,
)
from mvsself.data.transforms import resize_camera
from mvsself.geometry.cameras import project
from mvsself.io import MVSFormatError, read_cam_file, write_cam_file


def test_standard_dtu_split_lists():
    train, val, test = (read_scan_list(f"mvsnet:{s}") for s in ("train", "val", "test"))
    assert (len(train), len(val), len(test)) == (79, 18, 22)
    assert not (set(train) & set(val) or set(train) & set(test) or set(val) & set(test))
    assert "scan24" in test and "scan2" in train
    assert read_scan_list([1, "scan3"]) == ["scan1", "scan3"]
    with pytest.raises(ValueError, match="unknown packaged split"):
        read_scan_list("mvsnet:nope")


def test_real_scan24_loads_through_the_test_layout(scan24_root):
    scene = parse_test_layout_scene(scan24_root, "scan24")
    assert len(scene.views) == 49 and len(scene.pairs[0]) == 10
    cam = scene.views[0].camera
    assert cam.image_size == (640, 480) and cam.depth_min == 425.0 and cam.depth_max() == 905.0
    assert scene.views[0].mask is not None
    sample = MVSDataset([scene], n_src_views=4, image_size=(160, 120))[0]
    assert sample["images"].shape == (5, 3, 120, 160)
    assert sample["intrinsics"][0, 0, 0] == pytest.approx(cam.K[0, 0] / 4, rel=1e-5)


def test_dtu_training_scan_of_the_synthetic_data(tiny_synthetic):
    root, cfg = tiny_synthetic
    scene = parse_dtu_training_scan(root, 1, lights=list(range(cfg.n_lights)))
    assert scene.lights == list(range(cfg.n_lights))
    view = scene.views[0]
    assert view.camera.image_size == cfg.image_size and view.depth is not None and view.hr_images
    assert scene.eval_gt.points is not None and scene.eval_gt.obs_mask is not None and scene.eval_gt.plane is not None


def test_resizing_updates_intrinsics_with_a_known_answer(tiny_synthetic):
    root, cfg = tiny_synthetic
    scene = parse_dtu_training_scan(root, 1, lights=[0])
    full = MVSDataset([scene], n_src_views=2, lights=[0], depth_source="gt")[0]
    half_size = (cfg.image_size[0] // 2, cfg.image_size[1] // 2)
    half = MVSDataset([scene], n_src_views=2, lights=[0], depth_source="gt", image_size=half_size)[0]
    assert half["images"].shape[-2:] == (half_size[1], half_size[0])
    assert half["depth"].shape == (half_size[1], half_size[0])
    # the same 3D point lands at u' = (u + 0.5) / 2 - 0.5 in every view
    point = torch.tensor([[10.0, -5.0, 600.0]], dtype=torch.float64)
    for v in range(3):
        uv_full = project(point, full["intrinsics"][v].double())[0]
        uv_half = project(point, half["intrinsics"][v].double())[0]
        assert torch.allclose(uv_half, (uv_full + 0.5) / 2 - 0.5, atol=1e-4)
    hr = MVSDataset([scene], n_src_views=2, lights=[0], image_set="hr")[0]
    assert hr["images"].shape[-1] == cfg.hr_size[0]
    assert torch.allclose(hr["intrinsics"][0, 0, 0], full["intrinsics"][0, 0, 0] * cfg.hr_factor)


def test_resize_camera_refuses_a_changed_aspect_ratio(tiny_synthetic):
    root, _ = tiny_synthetic
    cam = parse_dtu_training_scan(root, 1, lights=[0]).views[0].camera
    with pytest.raises(MVSFormatError, match="aspect ratio changes"):
        resize_camera(cam, (64, 64))


def test_intrinsics_written_for_another_size(tiny_synthetic, tmp_path):
    root, cfg = tiny_synthetic
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    # cameras written for 4x larger images, as MVSNet's 640x512 vs 160x128 mix
    big = (cfg.image_size[0] * 4, cfg.image_size[1] * 4)
    for path in (copy / "Cameras/train").iterdir():
        write_cam_file(path, resize_camera(replace(read_cam_file(path), image_size=cfg.image_size), big))
    with pytest.raises(MVSFormatError, match=r"set data\.intrinsics_size"):
        parse_dtu_training_scan(copy, 1, lights=[0])
    scene = parse_dtu_training_scan(copy, 1, lights=[0], intrinsics_size=big)
    original = parse_dtu_training_scan(root, 1, lights=[0])
    assert np.allclose(scene.views[3].camera.K, original.views[3].camera.K, atol=1e-6)


def test_missing_and_bad_files_are_named(tiny_synthetic, tmp_path):
    root, _ = tiny_synthetic
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    layout = DTUTrainingLayout()
    image = layout.path(copy, "image", "scan1", 2, 1)
    image.unlink()
    with pytest.raises(MVSFormatError, match="missing image of view 2, light 1") as info:
        parse_dtu_training_scan(copy, 1, lights=[0, 1])
    assert str(image) in str(info.value)
    cam = layout.path(copy, "cams", "scan1", 3)
    cam.write_text(cam.read_text().replace("intrinsic", "intrinsix"))
    with pytest.raises(MVSFormatError, match="line 7"):
        parse_dtu_training_scan(copy, 1, lights=[0])


def test_test_layout_errors(scan24_root, tmp_path):
    copy = tmp_path / "real"
    shutil.copytree(scan24_root / "scan24", copy / "scan24")
    (copy / "scan24/images/00000007.png").unlink()
    with pytest.raises(MVSFormatError, match="names view 7, but there is no image"):
        parse_test_layout_scene(copy, "scan24")
    shutil.copy(scan24_root / "scan24/images/00000007.png", copy / "scan24/images/00000007.png")
    (copy / "scan24/cams/00000011_cam.txt").unlink()
    with pytest.raises(MVSFormatError, match="names view 11, but its camera file"):
        parse_test_layout_scene(copy, "scan24")
    with pytest.raises(MVSFormatError, match="scene folder does not exist"):
        parse_test_layout_scene(copy, "scan99")
