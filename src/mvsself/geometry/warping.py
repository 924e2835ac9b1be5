"""Warping source-view features into the reference view for depth hypotheses.

Pure tensor maths on the conventions of :mod:`mvsself.geometry.cameras`: extrinsics are
world->camera (``cam_T_world``), depth is z-depth in the reference camera, pixel centres are
integers and every ``grid_sample`` call runs with ``align_corners=False`` through
:func:`~mvsself.geometry.cameras.pixel_to_grid`.

Two ways to get source pixel coordinates for reference pixels:

* :func:`plane_homographies` + :func:`apply_homographies`: fronto-parallel planes ``z = d`` of
  the reference camera (the plane sweep of CVP-MVSNet's coarsest level). The homography of the
  plane is ``H_d = K_src (R + t n^T / d) K_ref^-1`` with ``n = (0, 0, 1)`` and
  ``src_T_ref = [R | t]``.
* :func:`project_depth_hypotheses`: one depth per reference pixel and hypothesis (the residual
  levels), ``q = (K_src R K_ref^-1 x) d + K_src t``.

Both give the same coordinates for a constant depth. :func:`sample_source` bilinearly samples
source features ``(B, C, Hs, Ws)`` at those coordinates and returns a volume ``(B, C, D, H, W)``
(zero outside the source image); channels-last source features sample about twice as fast on CPU
(the result is a contiguous volume either way, and the values do not depend on the layout).
To warp only the reference rows ``r0:r1``, pass ``crop_intrinsics(K_ref, 0, r0)`` and those rows'
depths.

Shapes: ``K`` ``(B, 3, 3)``, ``src_T_ref`` ``(B, 4, 4)`` (maps reference-camera points to the
source camera), depths ``(B, D)`` (planes) or ``(B, D, H, W)`` (per pixel), pixel coordinates
``(..., 2)`` as (u, v). Units: pixels and scene units (mm on DTU). Nothing here picks a device;
coordinates are computed in full float32 or float64 even inside ``torch.autocast`` or with TF32
matmuls allowed (:mod:`mvsself.geometry.precision`): float32 / float64 inputs keep their dtype,
float16 / bfloat16 ones give float32.

``K_ref_inv``: the functions that need ``inv(K_ref)`` take it precomputed (a warp of every source
and hypothesis piece of a cost volume would otherwise invert the same matrices hundreds of times,
each a host sync on CUDA); ``None`` computes it. Passing ``torch.linalg.inv(K_ref)`` gives the
same result, bit for bit.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from mvsself.geometry.cameras import invert_rigid, pixel_grid, pixel_to_grid
from mvsself.geometry.precision import full_precision

__all__ = [
    "apply_homographies",
    "plane_homographies",
    "project_depth_hypotheses",
    "reference_pixel_convention",
    "relative_pose",
    "sample_source",
    "warp_by_depth",
    "warp_by_homography",
]


@full_precision
def relative_pose(ref_T_world: Tensor, src_T_world: Tensor) -> Tensor:
    """``src_T_ref = src_T_world @ inv(ref_T_world)``: reference-camera points to source camera.

    ``ref_T_world`` ``(..., 4, 4)`` and ``src_T_world`` ``(..., 4, 4)`` broadcast against each
    other (e.g. ``(B, 1, 4, 4)`` with ``(B, N, 4, 4)``).
    """
    return src_T_world @ invert_rigid(ref_T_world)


@full_precision
def plane_homographies(
    K_ref: Tensor, K_src: Tensor, src_T_ref: Tensor, depths: Tensor, K_ref_inv: Tensor | None = None
) -> Tensor:
    """Homographies ``(B, D, 3, 3)`` mapping reference pixels to source pixels via the planes ``z = d``.

    Args:
        K_ref: ``(B, 3, 3)`` reference intrinsics (for the reference image size).
        K_src: ``(B, 3, 3)`` source intrinsics (for the source image size).
        src_T_ref: ``(B, 4, 4)`` rigid transform from the reference to the source camera.
        depths: ``(B, D)`` plane depths (z in the reference camera, scene units, > 0).
        K_ref_inv: ``torch.linalg.inv(K_ref)``, or ``None`` to compute it.

    Returns:
        ``H`` ``(B, D, 3, 3)`` with ``x_src ~ H[:, d] @ x_ref`` for homogeneous pixels.
    """
    R = src_T_ref[..., :3, :3]
    t = src_T_ref[..., :3, 3:]  # (B, 3, 1)
    n = torch.zeros_like(t).transpose(-1, -2)  # (B, 1, 3)
    n[..., 0, 2] = 1.0
    tn = (t @ n).unsqueeze(1)  # (B, 1, 3, 3)
    M = R.unsqueeze(1) + tn / depths[..., None, None]  # (B, D, 3, 3)
    K_ref_inv = torch.linalg.inv(K_ref) if K_ref_inv is None else K_ref_inv
    return K_src.unsqueeze(1) @ M @ K_ref_inv.unsqueeze(1)


@full_precision
def apply_homographies(H: Tensor, height: int, width: int, eps: float = 1e-8) -> Tensor:
    """Source pixel coordinates ``(B, D, height, width, 2)`` of every reference pixel under ``H`` ``(B, D, 3, 3)``.

    Points mapped to or behind the source camera's principal plane get coordinates far outside
    the image (their homogeneous scale is clamped to ``eps``), so sampling returns zeros there.
    """
    uv = pixel_grid(height, width, like=H).reshape(-1, 2)  # (HW, 2)
    uv1 = torch.cat((uv, torch.ones_like(uv[:, :1])), dim=-1)  # (HW, 3)
    q = uv1 @ H.transpose(-1, -2)  # (B, D, HW, 3)
    uv_src = q[..., :2] / q[..., 2:].clamp_min(eps)
    return uv_src.reshape(*H.shape[:2], height, width, 2)


@full_precision
def project_depth_hypotheses(
    depths: Tensor,
    K_ref: Tensor,
    K_src: Tensor,
    src_T_ref: Tensor,
    eps: float = 1e-8,
    K_ref_inv: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Project every reference pixel at every depth hypothesis into the source view.

    Args:
        depths: ``(B, D, H, W)`` z-depths in the reference camera (scene units), one per
            reference pixel and hypothesis (for planes use :func:`plane_homographies`).
        K_ref: ``(B, 3, 3)``; K_src: ``(B, 3, 3)``; src_T_ref: ``(B, 4, 4)``.
        K_ref_inv: ``torch.linalg.inv(K_ref)``, or ``None`` to compute it.

    Returns:
        ``uv`` ``(B, D, H, W, 2)`` source pixel coordinates and ``z`` ``(B, D, H, W)`` source
        depths. Points at or behind the source camera (``z <= eps``) get coordinates far outside
        the image.
    """
    B, _, H, W = depths.shape
    R = src_T_ref[..., :3, :3]
    t = src_T_ref[..., :3, 3]  # (B, 3)
    uv = pixel_grid(H, W, like=depths).reshape(-1, 2)
    uv1 = torch.cat((uv, torch.ones_like(uv[:, :1])), dim=-1)  # (HW, 3)
    A = K_src @ R @ (torch.linalg.inv(K_ref) if K_ref_inv is None else K_ref_inv)  # (B, 3, 3)
    a = (uv1 @ A.transpose(-1, -2)).reshape(B, 1, H, W, 3)  # rotated rays, per pixel
    b = (K_src @ t.unsqueeze(-1)).reshape(B, 1, 1, 1, 3)
    q = a * depths.unsqueeze(-1) + b  # (B, D, H, W, 3)
    z = q[..., 2]
    return q[..., :2] / z.clamp_min(eps).unsqueeze(-1), z


def reference_pixel_convention(uv: Tensor, height: int, width: int) -> Tensor:
    """Reproduce the reference code's pixel normalisation defect, for ``reference_compat`` only.

    The reference CVP-MVSNet normalises pixel coordinates as ``u / ((W - 1) / 2) - 1`` (the
    align-corners convention) and then samples with ``align_corners=False``. Feeding the result of
    this function to :func:`~mvsself.geometry.cameras.pixel_to_grid` gives exactly that grid:
    ``u' = u W / (W - 1) - 0.5`` (and likewise for ``v``), i.e. the pixel it really reads.
    """
    scale = uv.new_tensor([width / max(width - 1, 1), height / max(height - 1, 1)])
    return uv * scale - 0.5


def sample_source(features: Tensor, uv: Tensor, reference_convention: bool = False) -> Tensor:
    """Bilinearly sample ``features`` ``(B, C, Hs, Ws)`` at ``uv`` ``(B, D, H, W, 2)`` -> ``(B, C, D, H, W)``.

    Zero outside the source image (``padding_mode="zeros"``), ``align_corners=False``.
    ``reference_convention=True`` applies :func:`reference_pixel_convention` first.
    """
    B, D, H, W, _ = uv.shape
    Hs, Ws = features.shape[-2:]
    if reference_convention:
        uv = reference_pixel_convention(uv, Hs, Ws)
    grid = pixel_to_grid(uv, Hs, Ws).reshape(B, D * H, W, 2).to(features.dtype)
    out = F.grid_sample(features, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out.view(B, features.shape[1], D, H, W)


def warp_by_homography(
    features: Tensor,
    K_ref: Tensor,
    K_src: Tensor,
    src_T_ref: Tensor,
    depths: Tensor,
    height: int | None = None,
    width: int | None = None,
    reference_convention: bool = False,
    K_ref_inv: Tensor | None = None,
) -> Tensor:
    """Warp source ``features`` ``(B, C, Hs, Ws)`` onto the reference planes ``depths`` ``(B, D)``.

    Returns ``(B, C, D, height, width)``: entry ``[:, :, d, i, j]`` is the source feature seen by
    reference pixel ``(i, j)`` if the scene were the plane ``z = depths[:, d]``. The reference
    image size defaults to the source feature size.
    """
    height = features.shape[-2] if height is None else height
    width = features.shape[-1] if width is None else width
    H = plane_homographies(K_ref, K_src, src_T_ref, depths, K_ref_inv)
    uv = apply_homographies(H, height, width)
    return sample_source(features, uv, reference_convention=reference_convention)


def warp_by_depth(
    features: Tensor,
    K_ref: Tensor,
    K_src: Tensor,
    src_T_ref: Tensor,
    depths: Tensor,
    reference_convention: bool = False,
    K_ref_inv: Tensor | None = None,
) -> Tensor:
    """Warp source ``features`` ``(B, C, Hs, Ws)`` with per-pixel depth hypotheses ``(B, D, H, W)``.

    Returns ``(B, C, D, H, W)``: entry ``[:, :, d, i, j]`` is the source feature at the projection
    of reference pixel ``(i, j)`` at depth ``depths[:, d, i, j]``.
    """
    uv, _ = project_depth_hypotheses(depths, K_ref, K_src, src_T_ref, K_ref_inv=K_ref_inv)
    return sample_source(features, uv, reference_convention=reference_convention)
