"""The per-scene label shift chosen by the photographs (recon/shift.py) and the per-pixel check of the labels
(recon/photo_check.py): analytic renders of a textured plane."""

import numpy as np
import pytest

from mvsself.params import LabelCheckParams, LabelShiftParams
from mvsself.recon import PhotometricCheck, PhotometricShift
from mvsself.recon.shift import gray_images
from mvsself.types import Camera

WIDTH, HEIGHT, FOCAL = 96, 72, 300.0  # a pixel is 1.7 scene units on the plane
PLANE_Z, TILT = 500.0, 0.15  # the plane z = PLANE_Z + TILT * x in the reference camera (= world) frame
INTERVAL = 4.0  # the cameras' depth interval (about 0.2 px of disparity): the search spans +-INTERVAL


def _texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Smooth, aperiodic over the image: a few sinusoids of world position (periods of 5-20 pixels)."""
    t = 0.5 + 0.15 * np.sin(x / 4.1) * np.cos(y / 3.3) + 0.12 * np.sin((x + 2 * y) / 5.7)
    return t + 0.1 * np.cos((x - y) / 2.1 + 0.3) * np.sin(y / 2.7)


def _camera(centre_x: float, centre_y: float, scale: float = 1.0) -> Camera:
    """A camera at (centre_x, centre_y, 0) looking along +z, for an image ``scale`` times the base size."""
    width, height = round(WIDTH * scale), round(HEIGHT * scale)
    K = np.array([[FOCAL * scale, 0, (width - 1) / 2], [0, FOCAL * scale, (height - 1) / 2], [0, 0, 1]])
    cam_T_world = np.eye(4)
    cam_T_world[:3, 3] = [-centre_x, -centre_y, 0]
    return Camera(K, cam_T_world, 400.0, INTERVAL, 192, None, (width, height))


def _render(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(image (H, W, 3), z-depth (H, W)) of the plane seen by ``camera``, ray by ray."""
    width, height = camera.image_size
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays_x = (u - camera.K[0, 2]) / camera.K[0, 0]
    rays_y = (v - camera.K[1, 2]) / camera.K[1, 1]
    cx, cy = -camera.cam_T_world[0, 3], -camera.cam_T_world[1, 3]
    # world point (cx + z rx, cy + z ry, z) on the plane z = PLANE_Z + TILT * x
    z = (PLANE_Z + TILT * cx) / (1 - TILT * rays_x)
    image = _texture(cx + z * rays_x, cy + z * rays_y)
    return np.repeat(image[..., None], 3, -1).astype(np.float32), z.astype(np.float32)


CENTRES = {0: (0.0, 0.0), 1: (40.0, 0.0), 2: (-35.0, 10.0), 3: (5.0, 30.0)}  # baselines 30-40
PAIRS = {v: [(s, 1.0) for s in CENTRES if s != v] for v in CENTRES}


def _scene(label_scale: float = 1.0):
    cameras = {v: _camera(*c) for v, c in CENTRES.items()}
    images = {v: _render(c)[0] for v, c in cameras.items()}
    depths = {v: _render(_camera(*CENTRES[v], label_scale))[1] for v in CENTRES}
    return depths, images, cameras


def test_labels_on_the_surface_need_no_shift():
    depths, images, cameras = _scene()
    estimate = PhotometricShift().estimate(depths, images, cameras, PAIRS, INTERVAL)
    assert abs(estimate.shift) < 0.02 * INTERVAL
    assert not estimate.at_edge and estimate.pixels > 0.25 * len(CENTRES) * WIDTH * HEIGHT  # the views overlap so
    assert len(estimate.shifts) == len(estimate.cost) == 33 and estimate.shifts[16] == 0


@pytest.mark.parametrize("offset", [0.63, -0.41])
def test_a_shared_offset_is_taken_back_either_way(offset):
    depths, images, cameras = _scene()
    leaning = {v: d + offset * INTERVAL for v, d in depths.items()}
    estimate = PhotometricShift().estimate(leaning, images, cameras, PAIRS, INTERVAL)
    assert estimate.shift == pytest.approx(-offset * INTERVAL, abs=0.03 * INTERVAL)
    assert int(np.argmin(estimate.cost)) == int(np.argmin(np.abs(np.array(estimate.shifts) + offset * INTERVAL)))


def test_labels_at_half_the_image_size_give_the_same_shift():
    depths, images, cameras = _scene(label_scale=0.5)
    assert depths[0].shape == (HEIGHT // 2, WIDTH // 2)
    leaning = {v: d + 0.5 * INTERVAL for v, d in depths.items()}
    estimate = PhotometricShift().estimate(leaning, images, cameras, PAIRS, INTERVAL)
    assert estimate.shift == pytest.approx(-0.5 * INTERVAL, abs=0.03 * INTERVAL)


def test_pixels_without_a_label_are_not_scored():
    depths, images, cameras = _scene()
    full = PhotometricShift().estimate(depths, images, cameras, PAIRS, INTERVAL)
    holed = {v: np.where(np.arange(WIDTH) < WIDTH // 2, 0, d).astype(np.float32) for v, d in depths.items()}
    half = PhotometricShift().estimate(holed, images, cameras, PAIRS, INTERVAL)
    assert half.pixels < 0.6 * full.pixels and abs(half.shift) < 0.02 * INTERVAL


def test_an_offset_beyond_the_search_stops_at_its_edge():
    depths, images, cameras = _scene()
    leaning = {v: d + 1.6 * INTERVAL for v, d in depths.items()}
    estimate = PhotometricShift(max_shift=1.0).estimate(leaning, images, cameras, PAIRS, INTERVAL)
    assert estimate.at_edge and estimate.shift == pytest.approx(-INTERVAL)


def test_no_labels_give_no_shift():
    depths, images, cameras = _scene()
    empty = {v: np.zeros_like(d) for v, d in depths.items()}
    estimate = PhotometricShift().estimate(empty, images, cameras, PAIRS, INTERVAL)
    assert estimate.shift == 0 and estimate.pixels == 0


@pytest.mark.parametrize(
    ("field", "value"), [("max_shift", 0), ("steps", 0), ("window", 4), ("n_src_views", 0), ("image_set", "full")]
)
def test_bad_parameters_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        LabelShiftParams(**{field: value})


def test_test_time_views_are_moved_by_the_shift_their_photographs_prefer():
    from mvsself.eval.fusion import ViewPrediction, shifted_views

    depths, images, cameras = _scene()
    views = {
        v: ViewPrediction(
            np.where(depths[v] > 0, depths[v] - 0.7 * INTERVAL, 0),
            np.ones_like(depths[v]),
            cameras[v].K,
            cameras[v].cam_T_world,
            images[v],
            depths[v],
        )
        for v in CENTRES
    }
    moved, estimate = shifted_views(views, PAIRS, INTERVAL, PhotometricShift())
    assert estimate.shift == pytest.approx(0.7 * INTERVAL, abs=0.03 * INTERVAL)
    for v, view in moved.items():
        np.testing.assert_allclose(view.depth, views[v].depth + np.float32(estimate.shift), rtol=0, atol=1e-4)
        assert view.image is views[v].image and view.depth.dtype == np.float32


# The depth step that moves view 0's projections one pixel on average over its sources (disparity f b / z, so a
# step of z^2 / (f b)); the check's search and tolerance are in these pixels.
PIXEL = PLANE_Z**2 / (FOCAL * np.mean([np.hypot(*CENTRES[s]) for s, _ in PAIRS[0]]))


def _contradicted(depths, images, cameras, view: int = 0, check: PhotometricCheck | None = None) -> np.ndarray:
    sources = [s for s, _ in PAIRS[view]]
    check = PhotometricCheck() if check is None else check
    return check.contradicted(depths[view], view, gray_images(images), cameras, sources)


def test_labels_on_the_surface_are_not_contradicted():
    depths, images, cameras = _scene()
    contradicted = _contradicted(depths, images, cameras)
    assert contradicted.shape == depths[0].shape and contradicted.dtype == bool
    assert contradicted.mean() < 0.01


def test_a_patch_off_the_surface_is_contradicted_and_the_rest_kept():
    depths, images, cameras = _scene()
    off = np.zeros_like(depths[0], bool)
    off[20:50, 30:70] = True
    leaning = dict(depths)
    leaning[0] = np.where(off, depths[0] + 0.7 * PIXEL, depths[0]).astype(np.float32)
    contradicted = _contradicted(leaning, images, cameras)
    inner = np.zeros_like(off)
    inner[23:47, 33:67] = True  # the patch less the window's reach into the surface around it
    assert contradicted[inner].mean() > 0.95
    assert contradicted[~off].mean() < 0.02


def test_labels_within_the_tolerance_are_kept():
    depths, images, cameras = _scene()
    near = {v: d + 0.1 * PIXEL for v, d in depths.items()}  # within the tolerance, 0.25 px
    assert _contradicted(near, images, cameras).mean() < 0.01
    far = {v: d + 0.6 * PIXEL for v, d in depths.items()}
    assert _contradicted(far, images, cameras).mean() > 0.8


def test_labels_at_half_the_image_size_are_checked_on_the_images():
    depths, images, cameras = _scene(label_scale=0.5)
    assert depths[0].shape == (HEIGHT // 2, WIDTH // 2)
    assert _contradicted(depths, images, cameras).mean() < 0.01
    leaning = {v: d + 0.7 * PIXEL for v, d in depths.items()}
    assert _contradicted(leaning, images, cameras).mean() > 0.8


def test_what_the_photographs_cannot_judge_stays():
    depths, images, cameras = _scene()
    leaning = {v: d + 0.7 * PIXEL for v, d in depths.items()}
    flat = {v: np.full_like(image, 0.5) for v, image in images.items()}  # no texture: every depth looks alike
    assert not _contradicted(leaning, flat, cameras).any()
    assert not PhotometricCheck().contradicted(leaning[0], 0, gray_images(images), cameras, []).any()
    holes = np.where(np.arange(WIDTH) < WIDTH // 2, 0, leaning[0]).astype(np.float32)
    contradicted = _contradicted({**leaning, 0: holes}, images, cameras)
    assert not contradicted[:, : WIDTH // 2].any() and contradicted[:, WIDTH // 2 :].mean() > 0.5


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("search", 0),
        ("steps", 0),
        ("tolerance", 1.0),
        ("min_gap", -0.1),
        ("window", 4),
        ("n_src_views", 0),
        ("image_set", "full"),
    ],
)
def test_bad_check_parameters_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        LabelCheckParams(**{field: value})
