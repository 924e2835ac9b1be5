"""Depth hypotheses of the cost-volume pyramid and their spacing.

* :func:`plane_sweep_depths`: the coarsest level's fronto-parallel planes, uniform in
  ``[depth_min, depth_max]`` per sample.
* :func:`residual_hypotheses`: the finer levels' per-pixel hypotheses ``d + k * interval`` for
  ``k = -n/2 .. n/2 - 1`` around an upsampled depth map.
* :func:`pixel_depth_interval`: this project's spacing: per pixel, the depth step that moves
  the projection into the source views by ``pixel_interval`` pixels along their epipolar lines
  (first order, averaged over the source views). Derived only from the cameras and the current
  depth; no constant in scene units.
* :func:`reference_depth_interval`: the reference CVP-MVSNet's spacing (``reference_compat``):
  one number per sample, the image mean of the exact depth step that moves the projection into
  the *first* source view by one pixel along its epipolar line.

Conventions as in :mod:`mvsself.geometry.cameras` (world->camera extrinsics, z-depth, integer
pixel centres). ``K_ref`` ``(B, 3, 3)``, ``K_src`` ``(B, N, 3, 3)``, ``src_T_ref``
``(B, N, 4, 4)`` (reference camera -> source camera), depth ``(B, H, W)`` in scene units.
``K_ref_inv``: ``torch.linalg.inv(K_ref)`` when the caller has it (the same result, bit for bit),
else ``None``. Spacings are computed in full float32 / float64 whatever autocast or TF32 settings
are in force (:mod:`mvsself.geometry.precision`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from mvsself.geometry.cameras import pixel_grid
from mvsself.geometry.precision import full_precision

__all__ = [
    "epipolar_pixel_rate",
    "pixel_depth_interval",
    "plane_sweep_depths",
    "reference_depth_interval",
    "residual_hypotheses",
    "residual_offsets",
]


def plane_sweep_depths(depth_min: Tensor, depth_max: Tensor, n_planes: int) -> Tensor:
    """``(B, n_planes)`` depths ``depth_min + k (depth_max - depth_min) / (n_planes - 1)``, ends included.

    ``depth_min`` and ``depth_max`` are ``(B,)`` (scene units); each sample gets its own range.
    """
    if n_planes < 2:
        raise ValueError(f"n_planes must be >= 2, got {n_planes}")
    k = torch.arange(n_planes, device=depth_min.device, dtype=depth_min.dtype)
    step = (depth_max - depth_min) / (n_planes - 1)
    return depth_min.unsqueeze(-1) + k * step.unsqueeze(-1)


def residual_offsets(n: int, *, like: Tensor, centred: bool = False) -> Tensor:
    """The offsets ``k = -n/2, ..., n/2 - 1`` ``(n,)`` (``n`` even; the reference's), or with ``centred`` those
    plus 1/2, symmetric about 0, so that a flat distribution over them expects no residual; on ``like``'s
    device and dtype."""
    if n < 2 or n % 2:
        raise ValueError(f"the number of residual hypotheses must be even and >= 2, got {n}")
    k = torch.arange(-(n // 2), n // 2, device=like.device, dtype=like.dtype)
    return k + 0.5 if centred else k


def residual_hypotheses(depth: Tensor, interval: Tensor, n: int, centred: bool = False) -> Tensor:
    """Per-pixel hypotheses ``(B, n, H, W)``: ``depth + k * interval`` for ``k`` in :func:`residual_offsets`.

    Args:
        depth: ``(B, H, W)`` centre depth (e.g. the upsampled coarser estimate); gradients flow.
        interval: spacing, broadcastable to ``(B, H, W)`` (``(B, H, W)`` or ``(B, 1, 1)``).
    """
    k = residual_offsets(n, like=depth, centred=centred).view(1, n, 1, 1)
    return depth.unsqueeze(1) + k * interval.unsqueeze(1)


def _source_rays(
    depth: Tensor, K_ref: Tensor, K_src: Tensor, src_T_ref: Tensor, K_ref_inv: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """``a`` ``(B, N, H, W, 3)`` and ``b`` ``(B, N, 1, 1, 3)`` with ``q = a d + b`` the homogeneous source pixel."""
    B, H, W = depth.shape
    uv = pixel_grid(H, W, like=depth)
    uv1 = torch.cat((uv, torch.ones_like(uv[..., :1])), dim=-1).reshape(-1, 3)  # (HW, 3)
    R = src_T_ref[..., :3, :3]
    t = src_T_ref[..., :3, 3:]
    K_ref_inv = torch.linalg.inv(K_ref) if K_ref_inv is None else K_ref_inv
    A = K_src @ R @ K_ref_inv.unsqueeze(1)  # (B, N, 3, 3)
    N = A.shape[1]
    a = (uv1 @ A.transpose(-1, -2)).reshape(B, N, H, W, 3)
    b = (K_src @ t).reshape(B, N, 1, 1, 3)
    return a, b


@full_precision
def epipolar_pixel_rate(
    depth: Tensor, K_ref: Tensor, K_src: Tensor, src_T_ref: Tensor, K_ref_inv: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """How fast each reference pixel's projection moves in each source view as its depth changes.

    Returns ``rate`` ``(B, N, H, W)`` = ``|d u_src / d depth|`` in pixels per scene unit, at the
    given ``depth`` ``(B, H, W)``, and the source z-depth ``(B, N, H, W)`` of the point (the rate
    is meaningless where it is <= 0).
    """
    a, b = _source_rays(depth, K_ref, K_src, src_T_ref, K_ref_inv)
    q = a * depth[:, None, :, :, None] + b  # (B, N, H, W, 3)
    z = q[..., 2]
    z_safe = torch.where(z.abs() > 0, z, torch.ones_like(z))
    uv = q[..., :2] / z_safe.unsqueeze(-1)
    duv = (a[..., :2] - uv * a[..., 2:]) / z_safe.unsqueeze(-1)
    return torch.linalg.vector_norm(duv, dim=-1), z


@full_precision
def pixel_depth_interval(
    depth: Tensor,
    K_ref: Tensor,
    K_src: Tensor,
    src_T_ref: Tensor,
    pixel_interval: float = 1.0,
    max_interval: Tensor | float | None = None,
    K_ref_inv: Tensor | None = None,
) -> Tensor:
    """Per-pixel depth spacing ``(B, H, W)`` for hypotheses ``pixel_interval`` pixels apart in the sources.

    ``interval(x) = pixel_interval / mean_i rate_i(x)`` with ``rate_i`` from
    :func:`epipolar_pixel_rate` at the current ``depth``, averaged over the source views ``i`` in
    which the point lies in front of the camera: on average over the sources, adjacent hypotheses
    project ``pixel_interval`` pixels apart along the epipolar lines (to first order in the
    step). Where no source sees the point (or all baselines vanish) the spacing is capped by
    ``max_interval`` (broadcastable to ``(B, H, W)``), else it is the largest finite value.
    """
    rate, z = epipolar_pixel_rate(depth, K_ref, K_src, src_T_ref, K_ref_inv)
    valid = (z > 0).to(rate.dtype)
    mean_rate = (rate * valid).sum(1) / valid.sum(1).clamp_min(1.0)
    interval = pixel_interval / mean_rate.clamp_min(torch.finfo(rate.dtype).tiny)
    interval = interval.clamp_max(torch.finfo(rate.dtype).max)
    if max_interval is not None:
        interval = torch.minimum(interval, torch.as_tensor(max_interval, dtype=interval.dtype, device=interval.device))
    return interval


@full_precision
def reference_depth_interval(
    depth: Tensor, K_ref: Tensor, K_src: Tensor, src_T_ref: Tensor, pixel_interval: float = 1.0
) -> Tensor:
    """The reference CVP-MVSNet's spacing ``(B,)``: image mean of the exact one-pixel depth step in one source.

    For every reference pixel at ``depth`` ``(B, H, W)``: project it into the source view
    (``K_src`` ``(B, 3, 3)``, ``src_T_ref`` ``(B, 4, 4)``; the reference uses its first source),
    step ``pixel_interval`` pixels along the epipolar line (towards +u, as the reference does),
    and find the reference depth whose projection lands there; the result is the mean over the
    image of the absolute depth change. Computed in float64 where the device has it, returned in
    ``depth``'s dtype.
    """
    work = torch.float64 if depth.device.type != "mps" else depth.dtype
    d = depth.to(work)
    a, b = _source_rays(d, K_ref.to(work), K_src.to(work).unsqueeze(1), src_T_ref.to(work).unsqueeze(1))
    a, b = a[:, 0], b[:, 0]  # (B, H, W, 3), (B, 1, 1, 3)
    q1 = a * d.unsqueeze(-1) + b
    q2 = a * (d + 1.0).unsqueeze(-1) + b
    x1 = q1[..., :2] / q1[..., 2:]
    x2 = q2[..., :2] / q2[..., 2:]
    line = x2 - x1
    direction = line / torch.linalg.vector_norm(line, dim=-1, keepdim=True)
    direction = torch.where(line[..., :1] < 0, -direction, direction)  # the +u half of the line
    x3 = x1 + pixel_interval * direction
    # Solve q(d')_c / q(d')_z = x3_c on the coordinate c that moves most along the line.
    c = (direction[..., 1].abs() > direction[..., 0].abs()).long().unsqueeze(-1)  # (B, H, W, 1)
    a_c = a.gather(-1, c).squeeze(-1)
    b_c = b.expand_as(a).gather(-1, c).squeeze(-1)
    x3_c = x3.gather(-1, c).squeeze(-1)
    d3 = (x3_c * b[..., 2] - b_c) / (a_c - x3_c * a[..., 2])
    return (d - d3).abs().mean(dim=(-2, -1)).to(depth.dtype)
