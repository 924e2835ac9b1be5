"""Importing a COLMAP model into the MVSNet test layout: known answers for the view selection, the pixel
convention, the undistortion and the depth range, the layout read back, reruns and bad inputs."""

import ast
import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvsself.geometry.view_selection import view_selection_scores, view_selection_scores_sparse
from mvsself.io import MVSFormatError, read_cam_file, read_pair_file, read_pfm
from mvsself.io.colmap import ColmapCamera
from mvsself.photos import ImportParams, check_import_inputs, import_colmap, undistorted_intrinsics, undistortion_maps
from mvsself.photos.importer import undistort_image

from support import pycolmap_models

ROOT = Path(__file__).resolve().parents[2]
ORIGIN, UP = np.zeros(3), np.array([0.0, 0.0, 1.0])

# ---------------------------------------------------------------------------------------- helpers


def look_at(center, target=ORIGIN, up=UP):
    """World->camera 4x4 of a camera at ``center`` looking at ``target`` (x right, y down, z forward)."""
    forward = (target - center) / np.linalg.norm(target - center)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    R = np.stack([right, np.cross(forward, right), forward])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ center
    return T


def write_text_model(folder, cameras, images, points, tracks):
    """A COLMAP text model. ``cameras``: {id: (model, w, h, params)}; ``images``: [(id, cam_T_world, camera id,
    name)]; ``points`` (P, 3); ``tracks``: per point the image ids that see it (pinhole projections as 2D points)."""
    folder.mkdir(parents=True, exist_ok=True)
    lines = [f"{i} {m} {w} {h} " + " ".join(repr(float(p)) for p in params) for i, (m, w, h, params) in cameras.items()]
    (folder / "cameras.txt").write_text("# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n" + "\n".join(lines) + "\n")
    observations = {image_id: [] for image_id, *_ in images}
    point_lines = []
    for k, (xyz, track) in enumerate(zip(points, tracks, strict=True), start=1):
        elements = []
        for image_id in track:
            elements += [image_id, len(observations[image_id])]
            observations[image_id].append(k)
        point_lines.append(
            f"{k} {' '.join(repr(float(x)) for x in xyz)} 128 128 128 0.5 " + " ".join(map(str, elements))
        )
    (folder / "points3D.txt").write_text(
        "# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[]\n" + "\n".join(point_lines) + "\n"
    )
    image_lines = []
    for image_id, T, camera_id, name in images:
        x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
        model, _, _, params = cameras[camera_id]
        f = params[:2] if model in ("PINHOLE", "OPENCV", "FULL_OPENCV") else [params[0], params[0]]
        c = params[2:4] if model in ("PINHOLE", "OPENCV", "FULL_OPENCV") else params[1:3]
        ids = np.array(observations[image_id], dtype=int)
        cam = points[ids - 1] @ T[:3, :3].T + T[:3, 3] if len(ids) else np.zeros((0, 3))
        xy = cam[:, :2] / cam[:, 2:] * f + c
        pose = " ".join(repr(float(v)) for v in (w, x, y, z, *T[:3, 3]))
        image_lines.append(f"{image_id} {pose} {camera_id} {name}")
        image_lines.append(" ".join(f"{a!r} {b!r} {k}" for (a, b), k in zip(xy.tolist(), ids.tolist(), strict=True)))
    header = "# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n# POINTS2D[]\n"
    (folder / "images.txt").write_text(header + "\n".join(image_lines) + "\n")
    return folder


NAMES = ["e.png", "b.png", "d.png", "a.png", "c.png"]  # image ids 1..5: the view order is by name, not id


def small_rig(tmp_path, n_images=5, size=(64, 48), model="PINHOLE", params=(60.0, 62.0, 32.0, 24.0), seed=0):
    """Cameras on an arc 10 units from a cube of 200 points that all of them see; noise photographs."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1, 1, (200, 3))
    images = []
    for i in range(n_images):
        angle = math.radians(-30 + 15 * i)
        center = 10 * np.array([math.sin(angle), -math.cos(angle), 0.3])
        images.append((i + 1, look_at(center), 1, NAMES[i]))
    tracks = [[i + 1 for i in range(n_images)] for _ in points]
    model_dir = write_text_model(tmp_path / "sparse", {1: (model, *size, params)}, images, points, tracks)
    image_dir = tmp_path / "photos"
    image_dir.mkdir()
    for _, _, _, name in images:
        cv2.imwrite(str(image_dir / name), rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8))
    return model_dir, image_dir, images, points


# ----------------------------------------------------------------------------------- view selection


def test_view_selection_score_by_hand_on_three_cameras():
    # cameras on the x axis; each point sits on the perpendicular bisector of one pair, at the distance
    # that makes its triangulation angle a chosen theta, and only that pair sees it
    centers = np.array([[-1.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0]])

    def point(a, b, theta_deg):
        half = np.linalg.norm(centers[b] - centers[a]) / 2
        return (centers[a] + centers[b]) / 2 + np.array([0, 0, half / math.tan(math.radians(theta_deg) / 2)])

    seen_by = [((0, 1), 5.0), ((0, 1), 3.0), ((0, 2), 25.0), ((1, 2), 15.0)]
    points = np.array([point(a, b, theta) for (a, b), theta in seen_by] + [[0.0, 5.0, 5.0]])
    visible = np.zeros((3, len(points)), bool)
    for k, (pair, _) in enumerate(seen_by):
        visible[list(pair), k] = True
    visible[2, 4] = True  # seen by one view: counts for no pair
    # G(5) = 1; G(3) = exp(-(3 - 5)^2 / (2 * 1^2)) = exp(-2); G(25) = exp(-20^2 / (2 * 10^2)) = exp(-2);
    # G(15) = exp(-10^2 / (2 * 10^2)) = exp(-0.5)
    expected = np.zeros((3, 3))
    expected[0, 1] = expected[1, 0] = 1 + math.exp(-2)
    expected[0, 2] = expected[2, 0] = math.exp(-2)
    expected[1, 2] = expected[2, 1] = math.exp(-0.5)
    np.testing.assert_allclose(view_selection_scores(centers, points, visible), expected, atol=1e-12)
    obs_points, obs_views = np.nonzero(visible.T)
    sparse = view_selection_scores_sparse(centers, points, np.r_[obs_points, 0], np.r_[obs_views, 0])  # a repeat
    np.testing.assert_allclose(sparse, expected, atol=1e-12)


def test_sparse_and_dense_scores_agree_on_random_tracks():
    rng = np.random.default_rng(3)
    centers, points = rng.normal(0, 5, (7, 3)), rng.normal(0, 1, (300, 3))
    visible = rng.random((7, 300)) < 0.4
    obs_points, obs_views = np.nonzero(visible.T)
    dense = view_selection_scores(centers, points, visible)
    np.testing.assert_allclose(view_selection_scores_sparse(centers, points, obs_points, obs_views), dense, atol=1e-9)


# ---------------------------------------------------------------------------------- the layout read back


def test_import_writes_a_scene_that_the_test_layout_reads(tmp_path):
    from mvsself.data.layouts import parse_test_layout_scene

    model_dir, image_dir, images, points = small_rig(tmp_path)
    out = tmp_path / "out"
    params = ImportParams(max_side=32, n_sources=3, min_points=10)
    summary = import_colmap(model_dir, image_dir, out, "mine", params, progress=False)
    assert (summary.n_views, summary.n_written, summary.n_skipped, summary.image_size) == (5, 5, 0, (32, 24))

    scene = parse_test_layout_scene(out, "mine")
    assert sorted(scene.views) == [0, 1, 2, 3, 4]
    by_name = {name: (image_id, T) for image_id, T, _, name in images}
    table = [line.split(maxsplit=2) for line in (out / "mine/views.txt").read_text().splitlines()[1:]]
    assert [name for _, _, name in table] == sorted(NAMES)
    # K known answer: COLMAP (fx, fy, cx, cy) = (60, 62, 32, 24) on 64x48 is K = [[60, 0, 31.5], [0, 62, 23.5]]
    # here; halved to 32x24, u' = (u + 0.5) / 2 - 0.5: fx 30, cx 15.5, fy 31, cy 11.5
    K = np.array([[30.0, 0, 15.5], [0, 31.0, 11.5], [0, 0, 1]])
    for v, (view_index, image_id, name) in enumerate(table):
        assert int(view_index) == v and int(image_id) == by_name[name][0]
        camera = scene.views[v].camera
        assert camera.image_size == (32, 24)
        np.testing.assert_allclose(camera.K, K, atol=1e-9)
        np.testing.assert_allclose(camera.cam_T_world, by_name[name][1], atol=1e-8)
        depths = (points @ camera.cam_T_world[:3, :3].T + camera.cam_T_world[:3, 3])[:, 2]
        assert camera.depth_min < np.percentile(depths, 1) and camera.depth_max(192) > np.percentile(depths, 99)
        assert camera.depth_num == 192
        assert camera.depth_interval == pytest.approx((camera.depth_max() - camera.depth_min) / 192)
    # pair.txt: the score over the points both views see (all of them here), best first
    T = [by_name[name][1] for _, _, name in table]
    centers = np.array([-t[:3, :3].T @ t[:3, 3] for t in T])
    scores = view_selection_scores(centers, points, np.ones((5, len(points)), bool))
    for ref, sources in scene.pairs.items():
        assert [s for s, _ in sources] == [int(j) for j in np.argsort(-scores[ref]) if j != ref][:3]
        np.testing.assert_allclose([score for _, score in sources], [scores[ref, s] for s, _ in sources], atol=1e-4)
    manifest = json.loads((out / "mine/import.json").read_text())
    assert manifest["complete"] and manifest["counts"]["views"] == 5 and manifest["counts"]["points"] == 200
    assert manifest["source"]["model"] == str(model_dir.resolve()) and manifest["params"]["max_side"] == 32


def test_a_rerun_skips_what_is_done_and_another_import_is_refused(tmp_path):
    model_dir, image_dir, _, _ = small_rig(tmp_path)
    out, params = tmp_path / "out", ImportParams(min_points=10, n_sources=2)
    import_colmap(model_dir, image_dir, out, "s", params, progress=False)
    again = import_colmap(model_dir, image_dir, out, "s", params, progress=False)
    assert (again.n_written, again.n_skipped) == (0, 5)
    (out / "s/images/00000002.png").unlink()  # as if killed before that view
    assert import_colmap(model_dir, image_dir, out, "s", params, progress=False).n_written == 1
    other = ImportParams(min_points=10, n_sources=3)
    with pytest.raises(FileExistsError, match="holds another import"):
        check_import_inputs(model_dir, image_dir, out, "s", other)
    redone = import_colmap(model_dir, image_dir, out, "s", other, overwrite=True, progress=False)
    assert redone.n_written == 5 and len(read_pair_file(out / "s/pair.txt")[0]) == 3


def test_a_binary_model_from_pycolmap_imports_like_its_text(tmp_path):
    model_dir, image_dir, _, _ = small_rig(tmp_path)
    binary = tmp_path / "binary"
    binary.mkdir()
    pycolmap_models({"to_binary": str(model_dir), "out": str(binary)})
    params = ImportParams(min_points=10, n_sources=2)
    import_colmap(model_dir, image_dir, tmp_path / "out", "text", params, progress=False)
    import_colmap(binary, image_dir, tmp_path / "out", "binary", params, progress=False)
    for name in ["pair.txt", "views.txt", *(f"cams/{v:08d}_cam.txt" for v in range(5))]:
        assert (tmp_path / "out/binary" / name).read_text() == (tmp_path / "out/text" / name).read_text(), name
    assert json.loads((tmp_path / "out/binary/import.json").read_text())["source"]["model_format"] == "binary"


# -------------------------------------------------------------------------------------- undistortion


def colmap_distort(model, params, X):
    """COLMAP's projection of camera-frame points ``X`` (N, 3) to pixels, first pixel's centre at (0.5, 0.5)."""
    x, y = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    r2 = x * x + y * y
    p1 = p2 = 0.0
    if model == "SIMPLE_RADIAL":
        (f, cx, cy, k), fy = params, params[0]
        fx, radial = f, 1 + k * r2
    elif model == "RADIAL":
        (f, cx, cy, k1, k2), fy = params, params[0]
        fx, radial = f, 1 + k1 * r2 + k2 * r2**2
    elif model == "OPENCV":
        fx, fy, cx, cy, k1, k2, p1, p2 = params
        radial = 1 + k1 * r2 + k2 * r2**2
    else:  # FULL_OPENCV, the rational model
        fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6 = params
        radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], 1)


def bilinear(image, uv):
    """``image`` (H, W, C) at pixel coordinates ``uv`` (N, 2), pixel centres at integers."""
    u0, v0 = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    du, dv = (uv[:, 0] - u0)[:, None], (uv[:, 1] - v0)[:, None]
    top = image[v0, u0] * (1 - du) + image[v0, u0 + 1] * du
    return top * (1 - dv) + (image[v0 + 1, u0] * (1 - du) + image[v0 + 1, u0 + 1] * du) * dv


DISTORTED = {
    "SIMPLE_RADIAL": [70.0, 40.5, 29.0, -0.2],  # barrel
    "RADIAL": [70.0, 39.0, 31.0, 0.15, 0.05],  # pincushion
    "OPENCV": [72.0, 69.0, 41.0, 30.5, -0.15, 0.03, 0.004, -0.003],
    "FULL_OPENCV": [71.0, 70.0, 40.0, 30.0, -0.1, 0.02, 0.002, 0.001, 0.001, 0.1, 0.01, 0.001],
}


@pytest.mark.parametrize("model", list(DISTORTED))
def test_undistortion_moves_a_projected_point_to_its_pinhole_position(model):
    camera = ColmapCamera(1, model, 80, 60, np.array(DISTORTED[model]))
    K = undistorted_intrinsics(camera)
    maps = undistortion_maps(camera, K)
    # no invalid border: every pixel of the pinhole image samples the photograph inside its outer pixel centres
    assert maps[0].min() >= -1e-3 and maps[0].max() <= 79 + 1e-3
    assert maps[1].min() >= -1e-3 and maps[1].max() <= 59 + 1e-3
    assert min(maps[0].min(), maps[1].min(), 79 - maps[0].max(), 59 - maps[1].max()) < 0.5  # and it is the largest
    # the photograph of "where am I" images: each pixel holds its own coordinates (u, v), this project's convention
    v, u = np.mgrid[0:60, 0:80].astype(np.float32)
    undistorted = undistort_image(np.dstack([u, v]), maps)
    rng = np.random.default_rng(1)
    pinhole = np.column_stack([rng.uniform(2, 77, 50), rng.uniform(2, 57, 50)])  # where points land in the output
    X = np.column_stack([pinhole, np.ones(50)]) @ np.linalg.inv(K).T * rng.uniform(1, 5, (50, 1))
    seen = bilinear(undistorted.astype(np.float64), pinhole)
    expected = colmap_distort(model, DISTORTED[model], X) - 0.5  # where the distorted photograph shows each point
    assert np.abs(seen - expected).max() < 0.05


def test_a_distorted_model_is_undistorted_on_import(tmp_path):
    model_dir, image_dir, _, _ = small_rig(tmp_path, model="OPENCV", params=(60.0, 62.0, 32.0, 24.0, -0.2, 0, 0, 0))
    out = tmp_path / "out"
    summary = import_colmap(model_dir, image_dir, out, "s", ImportParams(min_points=10), progress=False)
    assert summary.n_undistorted == 5
    camera = ColmapCamera(1, "OPENCV", 64, 48, np.array([60.0, 62.0, 32.0, 24.0, -0.2, 0, 0, 0]))
    K = undistorted_intrinsics(camera)
    assert K[0, 0] < 60 * 0.97  # barrel distortion: the pinhole image sees wider than the raw focal length says
    np.testing.assert_allclose(read_cam_file(out / "s/cams/00000000_cam.txt").K, K, rtol=1e-9)
    raw = cv2.imread(str(image_dir / "a.png"))
    written = cv2.imread(str(out / "s/images/00000000.png"))
    np.testing.assert_array_equal(written, undistort_image(raw, undistortion_maps(camera, K)))
    assert np.abs(written.astype(int) - raw).mean() > 10


# ----------------------------------------------------------------------------------------- depth range


def test_depth_range_covers_the_true_depths_of_a_generated_scene(tmp_path):
    from mvsself.data.synthetic import generate_dataset

    from support import tiny_generator

    cfg = tiny_generator(
        train_scans=[],
        val_scans=[],
        test_scans=[1],
        n_views=6,
        n_pair_sources=3,
        image_size=(48, 36),
        n_lights=1,
        test_light=0,
        gt_point_spacing=4.0,
    )
    generate_dataset(tmp_path / "gen", cfg, progress=False)
    scene = tmp_path / "gen/test/scan1"
    cams = [read_cam_file(scene / f"cams/{v:08d}_cam.txt") for v in range(6)]
    depths = [read_pfm(scene / f"depths/{v:08d}.pfm") for v in range(6)]
    photos = [cv2.imread(str(scene / f"images/{v:08d}.png")) for v in range(6)]
    height, width = depths[0].shape
    K = cams[0].K
    # structure from motion's points: textured pixels (gradient above the median), their true surface point
    # with 0.3 % depth noise, seen by every view whose depth map agrees; 1 % gross outliers (a wrong match:
    # the depth off by a factor 0.5..2, the track of the true point)
    rng = np.random.default_rng(0)
    points, tracks = [], []
    for v, (cam, depth, photo) in enumerate(zip(cams, depths, photos, strict=True)):
        gray = cv2.cvtColor(photo, cv2.COLOR_BGR2GRAY).astype(np.float32)
        grad = np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1))
        candidates = np.flatnonzero((depth > 0) & (grad > np.median(grad[depth > 0])))
        pix = rng.choice(candidates, 250, replace=False)
        rows, cols = np.unravel_index(pix, depth.shape)
        d = depth[rows, cols] * (1 + rng.normal(0, 0.003, len(pix)))
        X_cam = np.column_stack([cols, rows, np.ones(len(pix))]) @ np.linalg.inv(K).T * d[:, None]
        R, t = cam.cam_T_world[:3, :3], cam.cam_T_world[:3, 3]
        world = (X_cam - t) @ R
        seen = []
        for other, other_depth in zip(cams, depths, strict=True):
            p = world @ other.cam_T_world[:3, :3].T + other.cam_T_world[:3, 3]
            uv = p @ K.T
            u, w = np.round(uv[:, 0] / uv[:, 2]).astype(int), np.round(uv[:, 1] / uv[:, 2]).astype(int)
            inside = (p[:, 2] > 0) & (u >= 0) & (u < width) & (w >= 0) & (w < height)
            z = np.where(inside, other_depth[np.clip(w, 0, height - 1), np.clip(u, 0, width - 1)], 0)
            seen.append(inside & (np.abs(z - p[:, 2]) < 0.01 * p[:, 2]))
        seen = np.array(seen)
        seen[v] = True
        outlier = rng.random(len(pix)) < 0.01
        X_out = X_cam[outlier] * rng.uniform(0.5, 2.0, (outlier.sum(), 1))
        world[outlier] = (X_out - t) @ R
        keep = seen.sum(0) >= 2
        points.append(world[keep])
        tracks += [list(np.flatnonzero(col) + 1) for col in seen[:, keep].T]
    points = np.concatenate(points)
    images = [(v + 1, cam.cam_T_world, 1, f"view_{v}.png") for v, cam in enumerate(cams)]
    colmap = [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5]
    model_dir = write_text_model(tmp_path / "sparse", {1: ("PINHOLE", width, height, colmap)}, images, points, tracks)
    (tmp_path / "photos").mkdir()
    for v in range(6):
        shutil.copy(scene / f"images/{v:08d}.png", tmp_path / f"photos/view_{v}.png")

    import_colmap(model_dir, tmp_path / "photos", tmp_path / "out", "gen", progress=False)
    coverage, ratio = [], []
    for v in range(6):
        cam = read_cam_file(tmp_path / f"out/gen/cams/{v:08d}_cam.txt")
        true = depths[v][depths[v] > 0]
        coverage.append(np.mean((true >= cam.depth_min) & (true <= cam.depth_max())))
        ratio.append((cam.depth_max() - cam.depth_min) / (true.max() - true.min()))
    print(f"depth range: coverage {min(coverage):.4f}..{max(coverage):.4f}, ratio {min(ratio):.3f}..{max(ratio):.3f}")
    assert min(coverage) >= 0.99 and max(ratio) <= 1.5


# ------------------------------------------------------------------------------------------ bad inputs


def _missing_images(model_dir, image_dir):
    (image_dir / "a.png").unlink()
    (image_dir / "c.png").unlink()
    return MVSFormatError, r"2 of the 5 images of the model .* are missing: a.png, c.png", image_dir


def _wrong_size(model_dir, image_dir):
    cv2.imwrite(str(image_dir / "d.png"), np.zeros((30, 40, 3), np.uint8))
    return MVSFormatError, r"image is 40x30, but its camera 1 in .*cameras.txt is 64x48", image_dir / "d.png"


def _two_images(model_dir, image_dir):
    text = (model_dir / "images.txt").read_text().splitlines()
    headers = [line for line in text if not line.startswith("#")][0:4:2]  # the first two images, no 2D points
    (model_dir / "images.txt").write_text("\n".join(h + "\n" for h in headers) + "\n")
    (model_dir / "points3D.txt").write_text("")
    return MVSFormatError, "the model has 2 registered images; multi-view stereo needs at least 3", None


def _few_points(model_dir, image_dir):
    text = (model_dir / "images.txt").read_text().splitlines()
    k = next(i for i, line in enumerate(text) if line.endswith(" b.png"))
    text[k + 1] = " ".join(text[k + 1].split()[:15]) + " " + " ".join("1 1 -1" for _ in range(195))
    (model_dir / "images.txt").write_text("\n".join(text) + "\n")
    lines = (model_dir / "points3D.txt").read_text().splitlines()  # drop image 2 from the tracks it left
    fixed = [lines[0]]
    for line in lines[1:]:
        tokens = line.split()
        track = [(a, b) for a, b in zip(tokens[8::2], tokens[9::2], strict=True) if a != "2" or int(b) < 5]
        fixed.append(" ".join(tokens[:8] + [x for pair in track for x in pair]))
    (model_dir / "points3D.txt").write_text("\n".join(fixed) + "\n")


@pytest.mark.parametrize("case", [_missing_images, _wrong_size, _two_images])
def test_bad_inputs_are_named_before_anything_is_written(tmp_path, case):
    model_dir, image_dir, _, _ = small_rig(tmp_path)
    error_type, message, path = case(model_dir, image_dir)
    for call in (check_import_inputs, import_colmap):
        with pytest.raises(error_type, match=message) as error:
            call(model_dir, image_dir, tmp_path / "out", "s", ImportParams(min_points=20))
        assert error.value.path == (path or model_dir / "images.txt")
        assert not (tmp_path / "out").exists()


def test_a_folder_that_is_not_an_import_is_refused(tmp_path):
    model_dir, image_dir, _, _ = small_rig(tmp_path)
    (tmp_path / "out/s").mkdir(parents=True)
    (tmp_path / "out/s/notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="is not an import folder"):
        import_colmap(model_dir, image_dir, tmp_path / "out", "s", ImportParams(min_points=10), progress=False)
    assert [p.name for p in (tmp_path / "out/s").iterdir()] == ["notes.txt"]
    with pytest.raises(ValueError, match="image_size or max_side"):
        ImportParams(image_size=(64, 48), max_side=32)


def test_the_checks_own_code_imports_no_torch():
    # the task layer checks the inputs before its heavy imports: no module of the import path imports torch
    # (or the data and training packages) at its top level; torch comes only with the writing
    files = ["src/mvsself/photos/__init__.py", "src/mvsself/photos/importer.py", "src/mvsself/io/colmap.py"]
    files.append("src/mvsself/geometry/view_selection.py")
    for name in files:
        tree = ast.parse((ROOT / name).read_text())
        top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
        modules = [a.name for n in top if isinstance(n, ast.Import) for a in n.names]
        modules += [n.module for n in top if isinstance(n, ast.ImportFrom)]
        heavy = [m for m in modules if m.split(".")[0] in ("torch", "lightning", "pycolmap", "open3d")]
        heavy += [m for m in modules if m.startswith(("mvsself.data", "mvsself.geometry.cameras", "mvsself.models"))]
        assert not heavy, (name, heavy)


def test_a_registered_image_that_sees_too_few_points_is_left_out_and_named(tmp_path, caplog):
    model_dir, image_dir, _, _ = small_rig(tmp_path)
    _few_points(model_dir, image_dir)
    summary = import_colmap(model_dir, image_dir, tmp_path / "out", "s", ImportParams(min_points=20), progress=False)
    assert summary.n_views == 4 and "fewer than 20 sparse points (min_points) and are left out: b.png" in caplog.text
    names = (tmp_path / "out/s/views.txt").read_text()
    assert "b.png" not in names and "a.png" in names and "c.png" in names
