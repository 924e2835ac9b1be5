"""COLMAP sparse models: read text and binary, checked field by field against pycolmap's own writer (run in a
process of its own: tests/pycolmap_models.py)."""

import shutil

import numpy as np
import pytest

from mvsself.io import MVSFormatError, read_colmap_model
from mvsself.io.colmap import CAMERA_MODELS, ColmapCamera, colmap_model_format

from support import pycolmap_models


def _model(folders: dict, models=tuple(CAMERA_MODELS), n_images=5, n_keypoints=12, seed=0) -> dict:
    """What pycolmap holds of its model (``tests/pycolmap_models.py``: one camera per model, images with poses
    and keypoints, points with tracks), written to each of ``folders`` (folder -> kinds) by pycolmap's writer."""
    for folder in folders:
        folder.mkdir(parents=True, exist_ok=True)
    make = dict(models=list(models), n_images=n_images, n_keypoints=n_keypoints, seed=seed)
    held = pycolmap_models({"make": make, "out": {str(f): kinds for f, kinds in folders.items()}})
    return {part: {int(k): v for k, v in items.items()} for part, items in held.items()}


@pytest.mark.parametrize("kind", ["text", "binary"])
def test_reads_every_field_that_pycolmap_wrote(tmp_path, kind):
    expected = _model({tmp_path / kind: [kind]})
    model = read_colmap_model(tmp_path / kind)
    assert model.format == kind
    assert sorted(model.cameras) == sorted(expected["cameras"])
    for camera_id, want in expected["cameras"].items():
        camera = model.cameras[camera_id]
        assert (camera.model, camera.width, camera.height) == (want["model"], want["width"], want["height"])
        np.testing.assert_allclose(camera.params, want["params"], rtol=1e-15, atol=0)
    assert sorted(model.images) == sorted(expected["images"])
    for image_id, want in expected["images"].items():
        image = model.images[image_id]
        assert (image.name, image.camera_id) == (want["name"], want["camera_id"])
        x, y, z, w = want["quat_xyzw"]
        np.testing.assert_allclose(image.qvec, [w, x, y, z], rtol=0, atol=1e-15)
        np.testing.assert_allclose(image.R, want["R"], rtol=0, atol=1e-14)
        np.testing.assert_allclose(image.tvec, want["t"], rtol=0, atol=1e-15)
        np.testing.assert_allclose(image.cam_T_world[:3], want["cam_T_world"], rtol=0, atol=1e-14)
        np.testing.assert_array_equal(image.xys, want["xys"])
        np.testing.assert_array_equal(image.point3D_ids, want["point3D_ids"])
        assert (image.point3D_ids[-3:] == -1).all()  # the keypoints left without a 3D point
    assert sorted(model.points) == sorted(expected["points"])
    for point_id, want in expected["points"].items():
        point = model.points[point_id]
        np.testing.assert_allclose(point.xyz, want["xyz"], rtol=1e-15, atol=0)
        np.testing.assert_array_equal(point.rgb, want["rgb"])
        assert point.error == pytest.approx(want["error"], rel=1e-15)
        np.testing.assert_array_equal(point.image_ids, want["image_ids"])
        np.testing.assert_array_equal(point.point2D_idxs, want["point2D_idxs"])


def test_binary_preferred_when_both_and_a_folder_without_a_model_is_named(tmp_path):
    both = tmp_path / "both"
    _model({both: ["text", "binary"]}, n_images=3)
    assert colmap_model_format(both) == "binary"
    (tmp_path / "sparse").mkdir()
    shutil.copytree(both, tmp_path / "sparse" / "0")
    with pytest.raises(MVSFormatError, match=r"no COLMAP model here.*\['0'\].*sparse/0") as error:
        read_colmap_model(tmp_path / "sparse")
    assert error.value.path == tmp_path / "sparse"
    (both / "points3D.bin").unlink()
    (both / "images.txt").unlink()
    with pytest.raises(MVSFormatError, match="incomplete COLMAP model") as error:
        read_colmap_model(both)
    assert "points3D.bin" in str(error.value) and "images.txt" in str(error.value)
    with pytest.raises(MVSFormatError, match="does not exist"):
        read_colmap_model(tmp_path / "nowhere")


@pytest.mark.parametrize("kind", ["text", "binary"])
def test_an_unsupported_camera_model_is_named_with_its_camera_and_file(tmp_path, kind):
    folder = tmp_path / kind
    _model({folder: [kind]}, models=("PINHOLE", "OPENCV_FISHEYE"), n_images=3)
    with pytest.raises(MVSFormatError, match="camera 8 uses the camera model OPENCV_FISHEYE, which is not supported"):
        read_colmap_model(folder)
    try:
        read_colmap_model(folder)
    except MVSFormatError as error:
        assert error.path.name == ("cameras.txt" if kind == "text" else "cameras.bin")
        assert error.line == (5 if kind == "text" else None)  # 3 comment lines, then cameras 7 and 8


def _text_model(folder, cameras="1 PINHOLE 64 48 100 100 32 24\n", images=None, points=None):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cameras.txt").write_text("# cameras\n" + cameras)
    if images is None:
        images = "".join(f"{i} 1 0 0 0 0 0 {i} 1 im{i}.png\n10 20 1 30 40 -1\n" for i in (1, 2, 3))
    (folder / "images.txt").write_text("# images\n# two lines each\n" + images)
    if points is None:
        points = "1 0.5 0.5 10 255 0 0 0.5 1 0 2 0 3 0\n"
    (folder / "points3D.txt").write_text("# points\n" + points)
    return folder


def test_hand_written_text_model_and_its_errors_name_file_and_line(tmp_path):
    model = read_colmap_model(_text_model(tmp_path / "ok"))
    assert [model.images[i].name for i in (1, 2, 3)] == ["im1.png", "im2.png", "im3.png"]
    np.testing.assert_array_equal(model.images[2].point3D_ids, [1, -1])
    np.testing.assert_array_equal(model.points[1].image_ids, [1, 2, 3])

    cases = [
        (dict(cameras="1 FOV 64 48 100 100 32 24 0.1\n"), "cameras.txt", 2, "camera 1 uses the camera model FOV"),
        (dict(cameras="1 PINHOLE 64 48 100 100 32\n"), "cameras.txt", 2, "needs 4 parameters"),
        (dict(cameras="1 PINHOLE 64 x 100 100 32 24\n"), "cameras.txt", 2, "integer CAMERA_ID, WIDTH, HEIGHT"),
        (dict(images="1 1 0 0 0 0 0 1 1 a.png\n10 20\n"), "images.txt", 4, "not triples"),
        (dict(images="1 2 0 0 0 0 0 1 1 a.png\n\n"), "images.txt", 3, "not a unit one"),
        (dict(images="1 1 0 0 0 0 0 1 9 a.png\n\n"), "images.txt", 3, "names camera 9"),
        (dict(images="1 1 0 0 0 0 0 1 1 a.png\n10 20 5\n"), "images.txt", 3, r"names 3D points .*\[5\]"),
        (dict(images="1 1 0 0 0 0 0 1 1 a.png\n"), "images.txt", 3, "no POINTS2D line"),
        (dict(points="1 0.5 0.5 10 255 0 0 0.5 1 0 7 0\n"), "points3D.txt", 2, "image not in images.txt: image 7"),
        (dict(points="1 0.5 0.5 10 255 0 0 0.5 1 3\n"), "points3D.txt", 2, "beyond those of images.txt"),
        (dict(points="1 0.5 0.5 ten 255 0 0 0.5 1 0\n"), "points3D.txt", 2, "numeric X Y Z"),
    ]
    for k, (files, name, line, message) in enumerate(cases):
        with pytest.raises(MVSFormatError, match=message) as error:
            read_colmap_model(_text_model(tmp_path / str(k), **files))
        assert (error.value.path.name, error.value.line) == (name, line), message
        assert f"{name}, line {line}" in str(error.value)


def test_truncated_binary_files_are_named(tmp_path):
    folder = tmp_path / "bin"
    _model({folder: ["binary"]}, n_images=3)
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        data = (folder / name).read_bytes()
        (folder / name).write_bytes(data[:-5])
        with pytest.raises(MVSFormatError, match=r"truncated\?") as error:
            read_colmap_model(folder)
        assert error.value.path == folder / name
        (folder / name).write_bytes(data + b"\0")
        with pytest.raises(MVSFormatError, match="1 bytes left"):
            read_colmap_model(folder)
        (folder / name).write_bytes(data)
    read_colmap_model(folder)


def test_intrinsics_move_colmap_pixel_centres_to_this_projects_and_distortion_is_opencvs():
    # COLMAP: the first pixel's centre is (0.5, 0.5), so cx = 32 is the middle of 64 pixels; here it is 31.5
    camera = ColmapCamera(1, "PINHOLE", 64, 48, np.array([100.0, 110.0, 32.0, 24.0]))
    np.testing.assert_array_equal(camera.K, [[100, 0, 31.5], [0, 110, 23.5], [0, 0, 1]])
    assert camera.distortion.size == 0 and not camera.is_distorted
    simple = ColmapCamera(2, "SIMPLE_RADIAL", 64, 48, np.array([90.0, 30.0, 20.0, -0.1]))
    np.testing.assert_array_equal(simple.K, [[90, 0, 29.5], [0, 90, 19.5], [0, 0, 1]])
    np.testing.assert_array_equal(simple.distortion, [-0.1, 0, 0, 0])
    full = ColmapCamera(3, "FULL_OPENCV", 64, 48, np.arange(1.0, 13.0))
    np.testing.assert_array_equal(full.distortion, np.arange(5.0, 13.0))
    # a point at (X, Y, Z) = (0.1, -0.05, 1) is seen by COLMAP at fx X / Z + cx = 42, fy Y / Z + cy = 18.5,
    # i.e. in pixel column 41 (its centre at 41.5 there), which is u = 41.5 in this project's convention
    uvw = camera.K @ np.array([0.1, -0.05, 1.0])
    np.testing.assert_allclose(uvw[:2] / uvw[2], [42 - 0.5, 18.5 - 0.5])
