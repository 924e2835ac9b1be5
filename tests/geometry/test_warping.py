"""Known-answer tests of the plane-sweep / per-pixel warps and of the depth hypotheses."""

from __future__ import annotations

import math

import pytest
import torch

from mvsself.geometry.cameras import pixel_grid, pixel_to_grid
from mvsself.geometry.hypotheses import (
    epipolar_pixel_rate,
    pixel_depth_interval,
    plane_sweep_depths,
    reference_depth_interval,
    residual_hypotheses,
    residual_offsets,
)
from mvsself.geometry.warping import (
    apply_homographies,
    plane_homographies,
    project_depth_hypotheses,
    reference_pixel_convention,
    relative_pose,
    sample_source,
    warp_by_depth,
    warp_by_homography,
)


def intrinsics(f: float, height: int, width: int, dtype=torch.float64) -> torch.Tensor:
    return torch.tensor([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]], dtype=dtype)


def rotation(axis: tuple[float, float, float], angle: float, dtype=torch.float64) -> torch.Tensor:
    a = torch.tensor(axis, dtype=dtype)
    a = a / a.norm()
    K = torch.tensor([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]], dtype=dtype)
    return torch.eye(3, dtype=dtype) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def pose(R: torch.Tensor, t) -> torch.Tensor:
    T = torch.eye(4, dtype=R.dtype)
    T[:3, :3] = R
    T[:3, 3] = torch.as_tensor(t, dtype=R.dtype)
    return T


def translation_x(b: float, dtype=torch.float64) -> torch.Tensor:
    """``src_T_ref`` of a source camera whose centre is at ``x = b`` in the reference frame."""
    return pose(torch.eye(3, dtype=dtype), (-b, 0.0, 0.0))


def general_pose(dtype=torch.float64) -> torch.Tensor:
    return pose(rotation((0.2, 1.0, 0.1), 0.12, dtype), (-0.6, 0.1, 0.05))


# ----------------------------------------------------------------------------- poses and conventions
def test_relative_pose_maps_reference_points_to_source():
    ref_T_world = pose(rotation((1, 0, 0), 0.3), (0.1, -0.2, 1.0))
    src_T_world = pose(rotation((0, 1, 1), -0.2), (0.5, 0.0, 0.3))
    p_world = torch.tensor([0.3, -0.1, 2.0], dtype=torch.float64)
    p_ref = ref_T_world[:3, :3] @ p_world + ref_T_world[:3, 3]
    p_src = src_T_world[:3, :3] @ p_world + src_T_world[:3, 3]
    src_T_ref = relative_pose(ref_T_world, src_T_world)
    torch.testing.assert_close(src_T_ref[:3, :3] @ p_ref + src_T_ref[:3, 3], p_src)


def test_reference_pixel_convention_reproduces_align_corners_normalisation():
    H, W = 7, 10
    uv = torch.rand(5, 2, dtype=torch.float64) * torch.tensor([W - 1, H - 1], dtype=torch.float64)
    expected = torch.stack((uv[:, 0] / ((W - 1) / 2) - 1, uv[:, 1] / ((H - 1) / 2) - 1), dim=-1)
    torch.testing.assert_close(pixel_to_grid(reference_pixel_convention(uv, H, W), H, W), expected)


# ----------------------------------------------------------------------------- warps with known answers
@pytest.mark.parametrize("mode", ["homography", "depth"])
def test_identical_cameras_give_the_identity_warp(mode):
    H, W, D = 6, 9, 3
    feats = torch.randn(2, 4, H, W, dtype=torch.float64)
    K = intrinsics(8.0, H, W).expand(2, 3, 3)
    T = torch.eye(4, dtype=torch.float64).expand(2, 4, 4)
    depths = torch.tensor([[1.0, 2.0, 5.0], [0.5, 3.0, 9.0]], dtype=torch.float64)
    if mode == "homography":
        out = warp_by_homography(feats, K, K, T, depths)
    else:
        per_pixel = depths[:, :, None, None] * (1 + torch.rand(2, D, H, W, dtype=torch.float64))
        out = warp_by_depth(feats, K, K, T, per_pixel)
    torch.testing.assert_close(out, feats.unsqueeze(2).expand(-1, -1, D, -1, -1))


def test_translation_along_x_shifts_by_the_disparity_f_b_over_z():
    """Source centre at x = b: a point at depth z appears f*b/z pixels further left in the source."""
    H, W = 5, 16
    f, b = 20.0, 0.5
    K = intrinsics(f, H, W)[None]
    T = translation_x(b)[None]
    feats = torch.randn(1, 3, H, W, dtype=torch.float64)
    depths = torch.tensor([[f * b / 4, f * b / 2, f * b / 1]], dtype=torch.float64)  # disparities 4, 2, 1 px
    out = warp_by_homography(feats, K, K, T, depths)
    for d, shift in enumerate((4, 2, 1)):
        torch.testing.assert_close(out[:, :, d, :, shift:], feats[..., : W - shift])
        assert out[:, :, d, :, :shift].abs().max() == 0  # outside the source image

    # Fractional disparities, per pixel: the projected u is exactly u - f b / z.
    z = 2.0 + 8.0 * torch.rand(1, 4, H, W, dtype=torch.float64)
    uv, z_src = project_depth_hypotheses(z, K, K, T)
    grid = pixel_grid(H, W, like=z)
    torch.testing.assert_close(uv[..., 0], grid[..., 0] - f * b / z)
    torch.testing.assert_close(uv[..., 1], grid[..., 1].expand_as(z))
    torch.testing.assert_close(z_src, z)


def _plane_scene(H, W, f, src_T_ref, z0, dtype=torch.float64):
    """Reference and source images of the textured plane z = z0 (reference frame), rendered analytically."""

    def texture(X, Y):
        return torch.stack((torch.sin(2.1 * X) * torch.cos(1.3 * Y), torch.cos(1.7 * X + 0.5 * Y)), dim=0)

    K = intrinsics(f, H, W, dtype)
    uv = pixel_grid(H, W, like=K)
    rays = torch.cat((uv, torch.ones_like(uv[..., :1])), -1) @ torch.linalg.inv(K).T  # z = 1
    ref_img = texture(rays[..., 0] * z0, rays[..., 1] * z0)
    # Source rays in the reference frame: origin c (source centre), direction R^T K^-1 x.
    R, t = src_T_ref[:3, :3], src_T_ref[:3, 3]
    c = -R.T @ t
    dirs = rays @ R  # (R^T r)^T = r^T R
    s = (z0 - c[2]) / dirs[..., 2]
    P = c + s.unsqueeze(-1) * dirs
    src_img = texture(P[..., 0], P[..., 1])
    return K, ref_img[None], src_img[None]


@pytest.mark.parametrize("src_T_ref", [translation_x(0.4), general_pose()], ids=["x-shift", "general"])
def test_textured_plane_warps_onto_the_reference_at_its_depth(src_T_ref):
    H, W, f, z0 = 40, 56, 60.0, 4.0
    K, ref_img, src_img = _plane_scene(H, W, f, src_T_ref, z0)
    depths = torch.tensor([[z0 * 0.7, z0, z0 * 1.4]], dtype=torch.float64)
    warped = warp_by_homography(src_img, K[None], K[None], src_T_ref[None], depths)
    uv = apply_homographies(plane_homographies(K[None], K[None], src_T_ref[None], depths), H, W)[0, 1]
    good = (uv[..., 0] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= H - 1)  # fully inside
    err = (warped - ref_img.unsqueeze(2)).abs().mean(1)  # (1, D, H, W)
    assert good.float().mean() > 0.5
    assert err[0, 1][good].max() < 0.05  # bilinear interpolation of a smooth texture
    for wrong in (0, 2):
        assert err[0, wrong][good].mean() > 10 * err[0, 1][good].mean()


def test_homography_and_per_pixel_projection_agree():
    H, W = 7, 11
    K_ref = intrinsics(9.0, H, W)[None]
    K_src = intrinsics(10.0, H, W)[None]
    K_src[0, 0, 2] += 0.7
    T = general_pose()[None]
    depths = torch.tensor([[1.5, 3.0, 7.0]], dtype=torch.float64)
    uv_h = apply_homographies(plane_homographies(K_ref, K_src, T, depths), H, W)
    uv_p, _ = project_depth_hypotheses(depths[:, :, None, None].expand(1, 3, H, W), K_ref, K_src, T)
    torch.testing.assert_close(uv_h, uv_p)


def test_points_behind_the_source_sample_zero():
    H, W = 4, 5
    K = intrinsics(5.0, H, W)[None]
    T = pose(torch.eye(3, dtype=torch.float64), (0.0, 0.0, -10.0))[None]  # source 10 units in front
    out = warp_by_depth(torch.ones(1, 1, H, W, dtype=torch.float64), K, K, T, torch.full((1, 1, H, W), 2.0).double())
    assert out.abs().max() == 0


def test_warps_pass_gradcheck():
    torch.manual_seed(0)
    H, W, D = 4, 5, 2
    K = intrinsics(6.0, H, W)[None]
    T = pose(rotation((0, 1, 0), 0.05), (-0.23, 0.07, 0.0))[None]
    feats = torch.randn(1, 2, H, W, dtype=torch.float64, requires_grad=True)
    planes = torch.tensor([[3.1, 4.3]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda f, d: warp_by_homography(f, K, K, T, d), (feats, planes))
    depth = (3.0 + torch.rand(1, D, H, W, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda f, d: warp_by_depth(f, K, K, T, d), (feats, depth))
    uv = (torch.rand(1, D, H, W, 2, dtype=torch.float64) * 3 + 0.3).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda f, u: sample_source(f, u, reference_convention=True), (feats, uv))


def test_warp_keeps_dtype_and_accepts_channels_last():
    H, W = 6, 8
    K = intrinsics(7.0, H, W, torch.float32)[None]
    T = translation_x(0.3, torch.float32)[None]
    feats = torch.randn(1, 3, H, W)
    planes = torch.tensor([[2.0, 3.0]])
    a = warp_by_homography(feats, K, K, T, planes)
    b = warp_by_homography(feats.contiguous(memory_format=torch.channels_last), K, K, T, planes)
    assert a.dtype == torch.float32 and a.shape == (1, 3, 2, H, W)
    torch.testing.assert_close(a, b)


# ----------------------------------------------------------------------------- hypotheses
def test_plane_sweep_depths_are_uniform_per_sample():
    d = plane_sweep_depths(torch.tensor([1.0, 10.0]), torch.tensor([2.0, 50.0]), 5)
    torch.testing.assert_close(d, torch.tensor([[1.0, 1.25, 1.5, 1.75, 2.0], [10.0, 20.0, 30.0, 40.0, 50.0]]))


def test_residual_hypotheses_offsets():
    assert residual_offsets(8, like=torch.zeros(())).tolist() == [-4, -3, -2, -1, 0, 1, 2, 3]
    h = residual_hypotheses(torch.full((1, 2, 3), 10.0), torch.full((1, 2, 3), 0.5), 4)
    assert h.shape == (1, 4, 2, 3)
    torch.testing.assert_close(h[0, :, 0, 0], torch.tensor([9.0, 9.5, 10.0, 10.5]))
    with pytest.raises(ValueError):
        residual_offsets(3, like=h)
    centred = residual_offsets(8, like=torch.zeros(()), centred=True)
    assert centred.tolist() == [-3.5, -2.5, -1.5, -0.5, 0.5, 1.5, 2.5, 3.5] and centred.sum() == 0
    flat = residual_hypotheses(torch.full((1, 2, 3), 10.0), torch.full((1, 2, 3), 0.5), 4, centred=True)
    assert flat.mean(1).eq(10.0).all()  # a flat distribution expects the upsampled depth itself


def _step_in_pixels(depth, interval, K, T):
    hyp = residual_hypotheses(depth, interval, 8)
    uv, _ = project_depth_hypotheses(hyp, K, K, T)
    return (uv[:, 1:] - uv[:, :-1]).norm(dim=-1)  # (B, 7, H, W)


def test_pixel_depth_interval_spaces_hypotheses_one_pixel_apart_in_the_source():
    H, W = 12, 16
    K = intrinsics(1000.0, H, W)[None]  # ~20 px of parallax per depth unit: hypotheses ~0.05 apart
    T = general_pose()[None]
    depth = 5.0 + torch.rand(1, H, W, dtype=torch.float64)
    interval = pixel_depth_interval(depth, K, K[:, None], T[:, None])
    assert interval.shape == (1, H, W) and interval.std() > 0  # per pixel
    steps = _step_in_pixels(depth, interval, K, T)  # steps k -> k + 1 for k = -4 .. 2
    centre = steps[:, 3:5].mean(1)  # the steps either side of the upsampled depth: one pixel, to second order
    torch.testing.assert_close(centre, torch.ones_like(centre), atol=0.005, rtol=0)
    torch.testing.assert_close(steps, torch.ones_like(steps), atol=0.1, rtol=0)  # second-order drift at the ends

    # Two sources: one pixel apart on average over the sources.
    T2 = pose(rotation((1, 0, 0), -0.05), (0.0, 0.35, 0.0))[None]
    interval2 = pixel_depth_interval(depth, K, K[:, None].expand(1, 2, 3, 3), torch.stack((T, T2), 1), 2.0)
    mean_step = (_step_in_pixels(depth, interval2, K, T) + _step_in_pixels(depth, interval2, K, T2))[:, 3:5].mean(1) / 2
    torch.testing.assert_close(mean_step, torch.full_like(mean_step, 2.0), atol=0.01, rtol=0)


def test_epipolar_pixel_rate_is_f_b_over_z_squared():
    H, W, f, b = 3, 4, 50.0, 0.2
    K = intrinsics(f, H, W)[None]
    depth = torch.full((1, H, W), 2.5, dtype=torch.float64)
    rate, z = epipolar_pixel_rate(depth, K, K[:, None], translation_x(b)[None, None])
    torch.testing.assert_close(rate, torch.full_like(rate, f * b / 2.5**2))
    torch.testing.assert_close(z, depth[:, None])


def test_pixel_depth_interval_is_capped_without_parallax():
    H, W = 3, 4
    K = intrinsics(10.0, H, W)[None]
    same = torch.eye(4, dtype=torch.float64)[None, None]
    interval = pixel_depth_interval(torch.full((1, H, W), 3.0).double(), K, K[:, None], same, max_interval=0.25)
    torch.testing.assert_close(interval, torch.full_like(interval, 0.25))


@pytest.mark.parametrize("b", [0.3, -0.3])
def test_reference_depth_interval_is_the_exact_one_pixel_step(b):
    """Pure x-translation: moving the source projection one pixel towards +u changes the depth from d to
    f b / (f b / d - 1) (source on the +x side) or f b / (f b / d + 1) (-x side)... for |f b / d| > 1."""
    H, W, f, d = 6, 8, 400.0, 4.0
    K = intrinsics(f, H, W)[None]
    depth = torch.full((1, H, W), d, dtype=torch.float64)
    got = reference_depth_interval(depth, K, K, translation_x(b)[None])
    fb = f * b
    d_new = fb / (fb / d - 1)  # u_src = u - fb/d  ->  u_src + 1 = u - fb/d_new
    torch.testing.assert_close(got, torch.tensor([abs(d_new - d)], dtype=torch.float64))
    # To first order it matches the per-pixel interval.
    first_order = pixel_depth_interval(depth, K, K[:, None], translation_x(b)[None, None])
    assert abs(first_order.mean().item() - got.item()) / got.item() < 0.1


def test_warping_a_band_of_rows_with_cropped_intrinsics_equals_the_slice():
    from mvsself.geometry.cameras import crop_intrinsics

    H, W = 9, 12
    K = intrinsics(11.0, H, W)[None]
    T = general_pose()[None]
    feats = torch.randn(1, 3, H, W, dtype=torch.float64)
    planes = torch.tensor([[2.0, 3.5, 6.0]], dtype=torch.float64)
    depth = 2.0 + 3.0 * torch.rand(1, 2, H, W, dtype=torch.float64)
    full_h = warp_by_homography(feats, K, K, T, planes)
    full_d = warp_by_depth(feats, K, K, T, depth)
    K_band = crop_intrinsics(K, 0, 3)
    torch.testing.assert_close(warp_by_homography(feats, K_band, K, T, planes, 4, W), full_h[:, :, :, 3:7])
    torch.testing.assert_close(warp_by_depth(feats, K_band, K, T, depth[:, :, 3:7]), full_d[:, :, :, 3:7])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_a_precomputed_inverse_gives_the_same_warps_and_spacing_bit_for_bit(dtype):
    """The network inverts K_ref once a level and passes it down; every result equals computing it inside."""
    torch.manual_seed(0)
    H, W = 9, 12
    K_ref = intrinsics(11.0, H, W, dtype)[None]
    K_src = torch.stack((intrinsics(10.0, H, W, dtype), intrinsics(12.0, H, W, dtype)))[None]  # (1, 2, 3, 3)
    T = torch.stack((general_pose(dtype), translation_x(0.4, dtype)))[None]  # (1, 2, 4, 4)
    K_inv = torch.linalg.inv(K_ref)
    feats = torch.randn(1, 3, H, W, dtype=dtype)
    planes = torch.tensor([[2.0, 3.5, 6.0]], dtype=dtype)
    depth = 2.0 + 3.0 * torch.rand(1, 2, H, W, dtype=dtype)
    pairs = [
        (
            plane_homographies(K_ref, K_src[:, 0], T[:, 0], planes),
            plane_homographies(K_ref, K_src[:, 0], T[:, 0], planes, K_inv),
        ),
        (
            warp_by_homography(feats, K_ref, K_src[:, 0], T[:, 0], planes),
            warp_by_homography(feats, K_ref, K_src[:, 0], T[:, 0], planes, K_ref_inv=K_inv),
        ),
        (
            warp_by_depth(feats, K_ref, K_src[:, 1], T[:, 1], depth),
            warp_by_depth(feats, K_ref, K_src[:, 1], T[:, 1], depth, K_ref_inv=K_inv),
        ),
        (
            project_depth_hypotheses(depth, K_ref, K_src[:, 0], T[:, 0])[0],
            project_depth_hypotheses(depth, K_ref, K_src[:, 0], T[:, 0], K_ref_inv=K_inv)[0],
        ),
        (
            epipolar_pixel_rate(depth[:, 0], K_ref, K_src, T)[0],
            epipolar_pixel_rate(depth[:, 0], K_ref, K_src, T, K_inv)[0],
        ),
        (
            pixel_depth_interval(depth[:, 0], K_ref, K_src, T, 1.0, 2.0),
            pixel_depth_interval(depth[:, 0], K_ref, K_src, T, 1.0, 2.0, K_inv),
        ),
    ]
    for i, (inside, given) in enumerate(pairs):
        assert torch.equal(inside, given), i
