"""Cross-view depth consistency: the depth re-projection error of the paper (sec. 3.3).

For a pixel ``x`` of view ``i`` with depth ``D_i(x)``: back-project it, project into view ``j``
at ``x_j``, read ``D_j(x_j)`` by bilinear interpolation, back-project that depth from view ``j``
and bring the point back into view ``i``; its z is ``d_ji(x)`` and the re-projection error is
``r_ji(x) = |D_i(x) - d_ji(x)|`` (scene units). Conventions are those of
:mod:`mvsself.geometry.cameras` (world->camera extrinsics, z-depth, integer pixel centres,
``align_corners=False``).

A sample of ``D_j`` is only trusted when all four bilinear neighbours hold a depth (a 0 = "no
depth" neighbour would drag the interpolated depth towards 0).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from mvsself.geometry.cameras import pixel_to_grid, project, transform_points, unproject
from mvsself.geometry.precision import full_precision
from mvsself.geometry.warping import relative_pose


class Reprojection(NamedTuple):
    """A reference depth map seen through ``N`` source depth maps (see :func:`reproject`)."""

    depth: Tensor  # (N, H, W) d_ji: z in the reference camera of the source's point at x_j
    valid: Tensor  # (N, H, W) bool: where the other fields mean something
    uv_src: Tensor  # (N, H, W, 2) x_j: where each reference pixel projects in source j
    uv_ref: Tensor  # (N, H, W, 2) where the source's point at x_j projects back in the reference


@full_precision
def reproject(
    depth_ref: Tensor, K_ref: Tensor, ref_T_world: Tensor, depth_src: Tensor, K_src: Tensor, src_T_world: Tensor
) -> Reprojection:
    """The reference depth map ``D_i`` checked against ``N`` source depth maps ``D_j``.

    Args:
        depth_ref: ``(H, W)`` reference depth ``D_i`` (0 = none); ``K_ref`` ``(3, 3)`` and
            ``ref_T_world`` ``(4, 4)`` for that size.
        depth_src: ``(N, Hs, Ws)`` depth maps of ``N`` source views ``D_j``; ``K_src``
            ``(N, 3, 3)``, ``src_T_world`` ``(N, 4, 4)``.

    ``valid``: the reference pixel has a depth, projects in front of source ``j`` and inside it,
    and all four source neighbours have one.
    """
    N, Hs, Ws = depth_src.shape
    H, W = depth_ref.shape
    src_T_ref = relative_pose(ref_T_world, src_T_world)  # (N, 4, 4)
    points_ref = unproject(depth_ref, K_ref).reshape(1, H * W, 3)
    points_src = transform_points(src_T_ref, points_ref)  # (N, HW, 3)
    uv_src, z_src = project(points_src, K_src)
    grid = pixel_to_grid(uv_src, Hs, Ws).reshape(N, H, W, 2)
    has_depth = (depth_src > 0).to(depth_src.dtype)
    sampled = F.grid_sample(
        torch.stack((depth_src, has_depth), dim=1), grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )  # (N, 2, H, W)
    depth_j, support = sampled[:, 0], sampled[:, 1]
    inside = (uv_src[..., 0] >= 0) & (uv_src[..., 0] <= Ws - 1) & (uv_src[..., 1] >= 0) & (uv_src[..., 1] <= Hs - 1)
    valid = (depth_ref > 0).unsqueeze(0) & (z_src > 0).reshape(N, H, W) & inside.reshape(N, H, W) & (support > 1 - 1e-4)
    # x_j with its interpolated depth, back into the reference camera
    uv_j = uv_src.reshape(N, H, W, 2)
    uv1 = torch.cat((uv_j, torch.ones_like(uv_j[..., :1])), dim=-1)
    points_j = (uv1 @ torch.linalg.inv(K_src).unsqueeze(1).transpose(-1, -2)) * depth_j.unsqueeze(-1)
    ref_T_src = relative_pose(src_T_world, ref_T_world.expand_as(src_T_world))
    points_back = transform_points(ref_T_src, points_j.reshape(N, H * W, 3))
    uv_back, z_back = project(points_back, K_ref)
    valid = valid & (z_back > 0).reshape(N, H, W)
    return Reprojection(z_back.reshape(N, H, W), valid, uv_j, uv_back.reshape(N, H, W, 2))


def reproject_depth(
    depth_ref: Tensor, K_ref: Tensor, ref_T_world: Tensor, depth_src: Tensor, K_src: Tensor, src_T_world: Tensor
) -> tuple[Tensor, Tensor]:
    """``d_ji`` ``(N, H, W)`` and ``valid`` of :func:`reproject`: the source depth maps seen back in the reference."""
    r = reproject(depth_ref, K_ref, ref_T_world, depth_src, K_src, src_T_world)
    return r.depth, r.valid


def reprojection_error(
    depth_ref: Tensor, K_ref: Tensor, ref_T_world: Tensor, depth_src: Tensor, K_src: Tensor, src_T_world: Tensor
) -> tuple[Tensor, Tensor]:
    """``r_ji = |D_i - d_ji|`` ``(N, H, W)`` (scene units) and where it is defined (``valid``)."""
    d_ji, valid = reproject_depth(depth_ref, K_ref, ref_T_world, depth_src, K_src, src_T_world)
    return (depth_ref.unsqueeze(0) - d_ji).abs(), valid
