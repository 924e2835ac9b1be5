"""Camera conventions of the whole project, stated once.

* **Extrinsics** are world->camera: ``x_cam = R @ x_world + t``, stored as a 4x4 matrix
  ``cam_T_world`` (the MVSNet ``*_cam.txt`` convention). The camera looks down +z,
  x right, y down (OpenCV).
* **Depth** is z-depth in the camera frame (not distance along the ray), in scene units
  (millimetres on DTU). A depth of 0 means "no value".
* **Pixels**: pixel ``(row i, column j)`` has its *centre* at ``u = j, v = i`` (integer
  centres, the OpenCV / MVSNet convention for ``K``). The image covers
  ``u in [-0.5, W - 0.5]``.
* **Normalised coordinates** for ``torch.nn.functional.grid_sample`` always use
  ``align_corners=False``: ``x_norm = (2 u + 1) / W - 1`` so that -1 and 1 are the outer
  image edges. :func:`pixel_to_grid` is the only place that converts.
* **Resizing** an image from ``(W, H)`` to ``(W', H')`` maps a pixel centre ``u`` to
  ``u' = s (u + 0.5) - 0.5`` with ``s = W' / W``; cropping at ``(x0, y0)`` maps ``u`` to
  ``u - x0``. :func:`scale_intrinsics` and :func:`crop_intrinsics` apply these to ``K``.

Shapes follow one table: points ``(..., 3)``, pixel coordinates ``(..., 2)`` as (u, v),
intrinsics ``(..., 3, 3)``, extrinsics ``(..., 4, 4)``. Every function works on any
device and keeps its inputs' dtype; those with matrix products compute them in full precision
inside ``torch.autocast`` or with TF32 allowed, and give float32 for float16 / bfloat16 inputs
(:mod:`mvsself.geometry.precision`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from mvsself.geometry.precision import full_precision


def scale_intrinsics(K: Tensor, sx: float, sy: float) -> Tensor:
    """``K`` for an image resized by factors ``(sx, sy)`` = new size / old size. ``(..., 3, 3)``."""
    K = K.clone()
    K[..., 0, 0] *= sx
    K[..., 0, 1] *= sx
    K[..., 0, 2] = sx * (K[..., 0, 2] + 0.5) - 0.5
    K[..., 1, 1] *= sy
    K[..., 1, 2] = sy * (K[..., 1, 2] + 0.5) - 0.5
    return K


def crop_intrinsics(K: Tensor, x0: float, y0: float) -> Tensor:
    """``K`` for the crop whose top-left pixel is column ``x0``, row ``y0`` of the old image."""
    K = K.clone()
    K[..., 0, 2] -= x0
    K[..., 1, 2] -= y0
    return K


@full_precision
def invert_rigid(a_T_b: Tensor) -> Tensor:
    """Inverse of rigid 4x4 transforms ``(..., 4, 4)`` (``b_T_a``), exact for rotations."""
    R = a_T_b[..., :3, :3]
    t = a_T_b[..., :3, 3:]
    b_T_a = torch.zeros_like(a_T_b)
    b_T_a[..., :3, :3] = R.transpose(-1, -2)
    b_T_a[..., :3, 3:] = -R.transpose(-1, -2) @ t
    b_T_a[..., 3, 3] = 1
    return b_T_a


@full_precision
def transform_points(a_T_b: Tensor, points_b: Tensor) -> Tensor:
    """Apply ``(..., 4, 4)`` transforms to points ``(..., N, 3)`` -> ``(..., N, 3)``."""
    R = a_T_b[..., :3, :3]
    t = a_T_b[..., :3, 3]
    return points_b @ R.transpose(-1, -2) + t.unsqueeze(-2)


@full_precision
def camera_centers(cam_T_world: Tensor) -> Tensor:
    """Camera centres in world coordinates ``(..., 3)`` from world->camera ``(..., 4, 4)``."""
    R = cam_T_world[..., :3, :3]
    t = cam_T_world[..., :3, 3:]
    return (-R.transpose(-1, -2) @ t).squeeze(-1)


def pixel_grid(height: int, width: int, *, like: Tensor) -> Tensor:
    """Pixel-centre coordinates ``(H, W, 2)`` as (u, v), on ``like``'s device and dtype."""
    v, u = torch.meshgrid(
        torch.arange(height, device=like.device, dtype=like.dtype),
        torch.arange(width, device=like.device, dtype=like.dtype),
        indexing="ij",
    )
    return torch.stack((u, v), dim=-1)


@full_precision
def unproject(depth: Tensor, K: Tensor) -> Tensor:
    """Back-project depth maps ``(..., H, W)`` with ``K`` ``(..., 3, 3)`` to camera-frame points ``(..., H, W, 3)``."""
    height, width = depth.shape[-2:]
    uv = pixel_grid(height, width, like=depth)
    uv1 = torch.cat((uv, torch.ones_like(uv[..., :1])), dim=-1)  # (H, W, 3)
    rays = uv1 @ torch.linalg.inv(K).unsqueeze(-3).transpose(-1, -2)  # (..., H, W, 3), z = 1
    return rays * depth.unsqueeze(-1)


@full_precision
def project(points_cam: Tensor, K: Tensor, eps: float = 1e-8) -> tuple[Tensor, Tensor]:
    """Project camera-frame points ``(..., N, 3)`` with ``K`` ``(..., 3, 3)``.

    Returns pixel coordinates ``(..., N, 2)`` and z-depth ``(..., N)``. Points at or
    behind the camera get finite but meaningless pixels; callers mask them by depth.
    """
    z = points_cam[..., 2]
    uvw = points_cam @ K.transpose(-1, -2)
    uv = uvw[..., :2] / z.clamp_min(eps).unsqueeze(-1)
    return uv, z


def pixel_to_grid(uv: Tensor, height: int, width: int) -> Tensor:
    """Pixel coordinates ``(..., 2)`` to ``grid_sample`` coordinates for ``align_corners=False``."""
    scale = uv.new_tensor([2.0 / width, 2.0 / height])
    return (uv + 0.5) * scale - 1.0
