import math

import pytest
import torch
import torch.nn.functional as F

from mvsself.geometry.cameras import (
    camera_centers,
    crop_intrinsics,
    invert_rigid,
    pixel_grid,
    pixel_to_grid,
    project,
    scale_intrinsics,
    transform_points,
    unproject,
)


def _K(dtype=torch.float64):
    return torch.tensor([[100.0, 0.0, 31.5], [0.0, 110.0, 23.5], [0.0, 0.0, 1.0]], dtype=dtype)


def _rotation(axis_angle):
    a = torch.tensor(axis_angle, dtype=torch.float64)
    theta = a.norm()
    k = a / theta
    Kx = torch.tensor([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]], dtype=torch.float64)
    return torch.eye(3, dtype=torch.float64) + math.sin(theta) * Kx + (1 - math.cos(theta)) * Kx @ Kx


def test_scale_intrinsics_maps_pixel_centres():
    # Image of 64x48, downsampled 4x to 16x12: the old pixel centres 1.5 and 5.5 are the
    # new pixel centres 0 and 1 (each new pixel averages 4 old ones).
    K = _K()
    point = torch.tensor([[0.3, -0.2, 2.0]], dtype=torch.float64)
    uv, _ = project(point, K)
    uv_small, _ = project(point, scale_intrinsics(K, 0.25, 0.25))
    assert torch.allclose(uv_small, 0.25 * (uv + 0.5) - 0.5)
    centre = scale_intrinsics(K, 0.25, 0.25)
    assert centre[0, 2].item() == pytest.approx(0.25 * 32 - 0.5)  # cx 31.5 is the image centre: stays the centre
    assert centre[0, 0].item() == pytest.approx(25.0)


def test_crop_intrinsics_shifts_principal_point():
    K = _K()
    point = torch.tensor([[0.1, 0.05, 1.5]], dtype=torch.float64)
    uv, _ = project(point, K)
    uv_crop, _ = project(point, crop_intrinsics(K, 10, 4))
    assert torch.allclose(uv_crop, uv - torch.tensor([10.0, 4.0], dtype=torch.float64))


def test_unproject_then_project_is_identity():
    K = _K()
    depth = torch.rand(48, 64, dtype=torch.float64) * 5 + 1
    points = unproject(depth, K)
    uv, z = project(points.reshape(-1, 3), K)
    assert torch.allclose(z, depth.reshape(-1))
    assert torch.allclose(uv, pixel_grid(48, 64, like=depth).reshape(-1, 2), atol=1e-9)


def test_rigid_inverse_and_camera_centre():
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = _rotation([0.3, -0.5, 0.2])
    T[:3, 3] = torch.tensor([1.0, -2.0, 3.0], dtype=torch.float64)
    assert torch.allclose(invert_rigid(T) @ T, torch.eye(4, dtype=torch.float64), atol=1e-12)
    center = camera_centers(T)
    assert torch.allclose(transform_points(T, center[None]), torch.zeros(1, 3, dtype=torch.float64), atol=1e-12)


def test_pixel_to_grid_samples_pixel_centres_exactly():
    image = torch.arange(5 * 7, dtype=torch.float64).reshape(1, 1, 5, 7)
    uv = pixel_grid(5, 7, like=image)
    grid = pixel_to_grid(uv, 5, 7)[None]
    sampled = F.grid_sample(image, grid, mode="bilinear", align_corners=False)
    assert torch.allclose(sampled, image, atol=1e-12)
    # half a pixel to the right is the mean of two neighbours
    shifted = F.grid_sample(
        image,
        pixel_to_grid(uv + torch.tensor([0.5, 0.0], dtype=torch.float64), 5, 7)[None],
        mode="bilinear",
        align_corners=False,
    )
    assert torch.allclose(shifted[..., :-1], image[..., :-1] + 0.5)


def test_functions_keep_dtype():
    K = _K(torch.float32)
    assert scale_intrinsics(K, 2, 2).dtype == torch.float32
    assert unproject(torch.ones(4, 4), K).dtype == torch.float32
