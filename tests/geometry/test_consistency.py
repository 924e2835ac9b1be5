"""Depth re-projection error with known answers: a fronto-parallel plane seen by two cameras."""

import math

import torch

from mvsself.geometry.consistency import reproject_depth, reprojection_error


def _camera(x: float, yaw_deg: float = 0.0):
    K = torch.tensor([[80.0, 0, 31.5], [0, 80.0, 23.5], [0, 0, 1]], dtype=torch.float64)
    a = math.radians(yaw_deg)
    R = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = R
    T[:3, 3] = -R @ torch.tensor([x, 0.0, 0.0], dtype=torch.float64)  # camera centre at (x, 0, 0)
    return K, T


def _plane_depth(K, T, z_world: float, H=48, W=64):
    """z-depth of the plane z_world seen by camera (K, T), by ray-plane intersection."""
    v, u = torch.meshgrid(torch.arange(H, dtype=K.dtype), torch.arange(W, dtype=K.dtype), indexing="ij")
    rays_cam = torch.stack((u, v, torch.ones_like(u)), -1) @ torch.linalg.inv(K).T
    R, t = T[:3, :3], T[:3, 3]
    center = -R.T @ t
    rays_world = rays_cam @ R  # R^T d
    s = (z_world - center[2]) / rays_world[..., 2]  # along rays whose camera z is 1: s is the z-depth
    return s


def test_consistent_plane_has_zero_error_and_identity_gives_input():
    K, T_ref = _camera(0.0)
    _, T_src = _camera(40.0, yaw_deg=-5.0)
    d_ref, d_src = _plane_depth(K, T_ref, 500.0), _plane_depth(K, T_src, 500.0)
    error, valid = reprojection_error(d_ref, K, T_ref, d_src[None], K[None], T_src[None])
    assert valid.float().mean() > 0.5
    # inverse depth, not depth, is affine in the pixels of a tilted view: bilinear reads are close, not exact
    assert error[valid].max() < 1e-3
    d_same, valid_same = reproject_depth(d_ref, K, T_ref, d_ref[None], K[None], T_ref[None])
    inner = valid_same[0]
    assert inner.float().mean() > 0.9
    torch.testing.assert_close(d_same[0][inner], d_ref[inner])


def test_error_equals_the_depth_offset_of_a_shifted_plane():
    K, T_ref = _camera(0.0)
    _, T_src = _camera(30.0)
    d_ref = _plane_depth(K, T_ref, 500.0)
    d_src = _plane_depth(K, T_src, 510.0)  # the source sees a plane 10 units further
    error, valid = reprojection_error(d_ref, K, T_ref, d_src[None], K[None], T_src[None])
    # same orientation: the point seen by the source at 510 is 10 further in the reference too
    torch.testing.assert_close(error[valid], torch.full_like(error[valid], 10.0), atol=1e-6, rtol=0)


def test_holes_and_out_of_view_pixels_are_invalid():
    K, T_ref = _camera(0.0)
    _, T_src = _camera(200.0)  # far to the side: part of the reference projects outside
    d_ref = _plane_depth(K, T_ref, 500.0)
    d_src = _plane_depth(K, T_src, 500.0)
    d_src[:, :10] = 0  # a hole
    _, valid = reproject_depth(d_ref, K, T_ref, d_src[None], K[None], T_src[None])
    assert 0 < valid.float().mean() < 0.9
    d_ref_hole = d_ref.clone()
    d_ref_hole[5, 5] = 0
    _, valid = reproject_depth(d_ref_hole, K, T_ref, d_src[None], K[None], T_src[None])
    assert not valid[0, 5, 5]


def test_float64_gradients():
    K, T_ref = _camera(0.0)
    _, T_src = _camera(30.0)
    d_ref = _plane_depth(K, T_ref, 500.0, 6, 8).requires_grad_()
    d_src = (_plane_depth(K, T_src, 505.0, 6, 8) + 0.3 * torch.rand(6, 8, dtype=torch.float64))[None]
    d_src.requires_grad_()
    # gradcheck the sampled depth away from bilinear cell borders
    torch.autograd.gradcheck(lambda a, b: reproject_depth(a, K, T_ref, b, K[None], T_src[None])[0], (d_ref, d_src))
