"""The built-in synthetic data: layout, geometry and appearance checked with independent code."""

import json

import numpy as np
import pytest

from mvsself.data.synthetic import SyntheticWriter, generate_dataset
from mvsself.data.synthetic import generator as generator_module

from support import mvsnet_read_cam, mvsnet_read_pairs, mvsnet_read_pfm, tiny_generator


def _bilinear(depth, u, v):
    """Bilinear samples at pixel-centre coordinates, with the spread of the 4 neighbours."""
    h, w = depth.shape
    x0, y0 = np.floor(u).astype(int), np.floor(v).astype(int)
    inside = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h)
    x0, y0, fx, fy = x0[inside], y0[inside], (u - np.floor(u))[inside], (v - np.floor(v))[inside]
    d = np.stack([depth[y0, x0], depth[y0, x0 + 1], depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]])
    value = (d[0] * (1 - fx) + d[1] * fx) * (1 - fy) + (d[2] * (1 - fx) + d[3] * fx) * fy
    return inside, value, d.min(0), d.max(0)


def test_layout_parses_with_an_independent_mvsnet_reader(tiny_synthetic):
    root, cfg = tiny_synthetic
    pairs = mvsnet_read_pairs(root / "Cameras/pair.txt")
    assert sorted(pairs) == list(range(cfg.n_views))
    assert all(len(src) == cfg.n_pair_sources and ref not in src for ref, src in pairs.items())
    for scan in cfg.all_scans:
        for v in range(cfg.n_views):
            extrinsic, _, depth_min, _ = mvsnet_read_cam(root / f"Cameras/train/{v:08d}_cam.txt")
            assert np.allclose(extrinsic[:3, :3] @ extrinsic[:3, :3].T, np.eye(3), atol=1e-5)
            depth = mvsnet_read_pfm(root / f"Depths/scan{scan}_train/depth_map_{v:04d}.pfm")
            assert depth.shape == (cfg.image_size[1], cfg.image_size[0])
            assert depth[depth > 0].min() > depth_min
            for light in range(cfg.n_lights):
                assert (root / f"Rectified/scan{scan}_train/rect_{v + 1:03d}_{light}_r5000.png").is_file()
                assert (root / f"Rectified/scan{scan}/rect_{v + 1:03d}_{light}_r5000.png").is_file()
        for name in (
            f"Points/stl/stl{scan:03d}_total.ply",
            f"ObsMask/ObsMask{scan}_10.mat",
            f"ObsMask/Plane{scan}.mat",
        ):
            assert (root / name).is_file()
    test = root / "test" / f"scan{cfg.test_scans[0]}"
    assert mvsnet_read_pairs(test / "pair.txt") == pairs
    _, K_hr, _, _ = mvsnet_read_cam(test / "cams/00000000_cam.txt")
    _, K, _, _ = mvsnet_read_cam(root / "Cameras/train/00000000_cam.txt")
    assert K_hr[0, 0] == pytest.approx(cfg.hr_factor * K[0, 0], rel=1e-6)
    assert (root / "lists/train.txt").read_text().split() == [f"scan{s}" for s in cfg.train_scans]


def test_ground_truth_depth_reprojects_consistently(tmp_path):
    # The generator's promise at the default training resolution: >= 95 % of co-visible pixels
    # agree within 0.5 % of depth. Occluded pixels (something clearly in front in view j)
    # and pixels across depth edges are not co-visible.
    cfg = tiny_generator(
        train_scans=[1],
        val_scans=[],
        test_scans=[],
        n_views=10,
        image_size=(160, 128),
        hr_factor=1,
        n_lights=1,
        test_light=0,
        gt_point_spacing=4.0,
    )
    generate_dataset(tmp_path, cfg, progress=False)
    pairs = mvsnet_read_pairs(tmp_path / "Cameras/pair.txt")
    cams = {v: mvsnet_read_cam(tmp_path / f"Cameras/train/{v:08d}_cam.txt") for v in pairs}
    depths = {
        v: mvsnet_read_pfm(tmp_path / f"Depths/scan1_train/depth_map_{v:04d}.pfm").astype(np.float64) for v in pairs
    }
    agree = total = 0
    for i in pairs:
        E_i, K_i = (c.astype(np.float64) for c in cams[i][:2])
        h, w = depths[i].shape
        v_i, u_i = np.nonzero(depths[i] > 0)
        d_i = depths[i][v_i, u_i]
        cam_pts = np.linalg.inv(K_i) @ np.stack([u_i, v_i, np.ones_like(u_i)]) * d_i
        world = np.linalg.inv(E_i) @ np.vstack([cam_pts, np.ones_like(d_i)])
        for j in pairs[i][:4]:
            E_j, K_j = (c.astype(np.float64) for c in cams[j][:2])
            p_j = (E_j @ world)[:3]
            uv = K_j @ p_j
            inside, d_j, lo, hi = _bilinear(depths[j], uv[0] / uv[2], uv[1] / uv[2])
            z = p_j[2][inside]
            covisible = (lo > 0) & (hi - lo < 0.02 * z) & (d_j > 0.95 * z)
            total += covisible.sum()
            agree += (np.abs(d_j - z) <= 0.005 * z)[covisible].sum()
    assert total > 0.3 * 10 * 4 * h * w  # most pixels are seen by the paired views
    assert agree / total >= 0.95, f"only {agree / total:.3%} of co-visible pixels agree"


def test_lighting_changes_the_images(tiny_synthetic):
    from mvsself.io import read_image

    root, _ = tiny_synthetic
    a = read_image(root / "Rectified/scan1_train/rect_001_0_r5000.png")
    b = read_image(root / "Rectified/scan1_train/rect_001_1_r5000.png")
    assert np.abs(a - b).mean() > 0.02
    depth = mvsnet_read_pfm(root / "Depths/scan1_train/depth_map_0000.pfm")
    assert a[depth > 0].std() > 0.05  # textured
    assert a[depth == 0].mean() < 0.05  # dark background where there is no surface


def test_same_seed_same_data_and_other_seed_other_data(tmp_path):
    cfg = tiny_generator(val_scans=[], test_scans=[], n_views=4, n_pair_sources=2, n_lights=1, test_light=0)
    generate_dataset(tmp_path / "a", cfg, progress=False)
    generate_dataset(tmp_path / "b", cfg, progress=False)
    cfg.seed = 1
    generate_dataset(tmp_path / "c", cfg, progress=False)
    name = "Rectified/scan1_train/rect_001_0_r5000.png"
    assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert (tmp_path / "a" / name).read_bytes() != (tmp_path / "c" / name).read_bytes()


def test_killed_generation_resumes_without_redoing_finished_scans(tmp_path, monkeypatch):
    cfg = tiny_generator(
        train_scans=[1, 2], val_scans=[], test_scans=[], n_views=4, n_pair_sources=2, n_lights=1, test_light=0
    )
    original = generator_module.SyntheticWriter._write_scan
    calls = []

    def dies_on_scan_2(self, scan, rig, bar):
        calls.append(scan)
        if scan == 2:
            raise KeyboardInterrupt("killed")
        return original(self, scan, rig, bar)

    monkeypatch.setattr(generator_module.SyntheticWriter, "_write_scan", dies_on_scan_2)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(tmp_path, cfg, progress=False)
    finished = tmp_path / "Depths/scan1_train/depth_map_0000.pfm"
    stamp = finished.stat().st_mtime_ns
    assert not SyntheticWriter(tmp_path, cfg).is_complete()
    monkeypatch.setattr(generator_module.SyntheticWriter, "_write_scan", original)
    metrics = generate_dataset(tmp_path, cfg, progress=False)
    assert metrics["data/scans_generated"] == 1  # only scan 2
    assert finished.stat().st_mtime_ns == stamp
    assert SyntheticWriter(tmp_path, cfg).is_complete()
    assert json.loads((tmp_path / "synthetic_manifest.json").read_text())["complete"]
    assert not list(tmp_path.rglob("*.tmp"))


def test_refuses_to_overwrite_other_data(tmp_path):
    cfg = tiny_generator(val_scans=[], test_scans=[], n_views=4, n_pair_sources=2, n_lights=1, test_light=0)
    generate_dataset(tmp_path / "d", cfg, progress=False)
    cfg.n_views = 5
    with pytest.raises(FileExistsError, match="other parameters"):
        generate_dataset(tmp_path / "d", cfg, progress=False)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("precious")
    with pytest.raises(FileExistsError, match="not a synthetic dataset folder"):
        generate_dataset(tmp_path / "mine", cfg, progress=False)
    assert (tmp_path / "mine" / "thesis.tex").read_text() == "precious"
    manifest = tmp_path / "d" / "synthetic_manifest.json"
    manifest.write_text(json.dumps({**json.loads(manifest.read_text()), "format": 1}))
    with pytest.raises(FileExistsError, match=r"an earlier format \(1, now 2"):
        generate_dataset(tmp_path / "d", cfg, progress=False)


def test_bad_generator_parameters():
    with pytest.raises(ValueError, match="distinct"):
        tiny_generator(train_scans=[1], test_scans=[1])
    with pytest.raises(ValueError, match="test_light"):
        tiny_generator(n_lights=2, test_light=5)


def test_photo_texture_lays_the_photograph_on_a_plane_pixel_for_pixel_and_mirrors_past_its_edges():
    from mvsself.data.synthetic.textures import PhotoTexture

    rng = np.random.default_rng(0)
    photo = rng.random((5, 7, 3)).astype(np.float32)
    texture = PhotoTexture(photo, scale=2.0, offset=np.zeros(3), angle=0.0)
    up = np.tile([0.0, 0.0, 1.0], (3, 1))
    # a ground point (x, y, 0) looks at the xy plane: pixel (u, v) = (x, -y) / scale
    points = np.array([[2.0 * 3, -2.0 * 4, 0.0], [2.0 * 2.5, -2.0 * 1, 0.0], [2.0 * 8, -2.0 * 1, 0.0]])
    albedo = texture.albedo(points, up)
    np.testing.assert_allclose(albedo[0], photo[4, 3], atol=1e-6)
    np.testing.assert_allclose(albedo[1], 0.5 * (photo[1, 2] + photo[1, 3]), atol=1e-6)
    np.testing.assert_allclose(albedo[2], photo[1, 4], atol=1e-6)  # u = 8 mirrors to 2 * 6 - 8 = 4
    # a wall facing +x looks at the yz plane
    wall = texture.albedo(np.array([[9.0, 2.0 * 3, -2.0 * 2]]), np.array([[1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(wall[0], photo[2, 3], atol=1e-6)


def test_photographs_change_the_textures_and_nothing_else(tmp_path):
    from mvsself.io import read_image, read_mask

    cfg = tiny_generator(train_scans=[], val_scans=[], n_lights=1, test_light=0)
    generate_dataset(tmp_path / "noise", cfg, progress=False)
    cfg.texture_photos = ["dtu_scan24_a.jpg", "dtu_scan24_b.jpg"]
    generate_dataset(tmp_path / "photos", cfg, progress=False)
    scan = "test/scan2"
    for v in range(cfg.n_views):
        depth = [mvsnet_read_pfm(tmp_path / root / scan / f"depths/{v:08d}.pfm") for root in ("noise", "photos")]
        np.testing.assert_array_equal(depth[0], depth[1])
        images = [read_image(tmp_path / root / scan / f"images/{v:08d}.png") for root in ("noise", "photos")]
        assert np.abs(images[0] - images[1]).mean() > 0.05
        mask = read_mask(tmp_path / "photos" / scan / f"masks/{v:08d}.png")
        assert 0.02 < mask.mean() < 0.9 and not mask[depth[0] == 0].any()  # objects only: no sky, not the ground


def test_a_missing_photograph_is_named_before_anything_is_written(tmp_path):
    cfg = tiny_generator(texture_photos=["no_such_photo.jpg"])
    with pytest.raises(FileNotFoundError, match=r"no_such_photo\.jpg.*dtu_scan24_a\.jpg"):
        generate_dataset(tmp_path / "d", cfg, progress=False)
    assert not (tmp_path / "d" / "test").exists()
