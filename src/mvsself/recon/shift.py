"""The depth shift a scene's labels need, chosen by the photographs alone.

A lean that every view of a scene shares passes every multi-view consistency test, so the labels keep the
lean of the model they came from. The photographs do not: at the right depth, a reference patch and its
projection into a source view look alike. :class:`PhotometricShift` adds one shift ``delta`` (scene units,
along each reference camera's z axis) to every label of a scene, for each ``delta`` of a search grid warps
each view's sources into it at ``label + delta``, and keeps the ``delta`` of the lowest mean matching cost
(1 - ZNCC over a small window), refined by a parabola through the lowest grid point and its neighbours.

Conventions are :mod:`mvsself.geometry.warping`'s (world->camera extrinsics, z-depth, integer pixel centres).
Labels of another size than the images are resampled bilinearly with pixel centres aligned (the convention
of :func:`~mvsself.geometry.cameras.scale_intrinsics`); a pixel whose resampling touches a pixel without a
label is left out, and so is a pixel whose patch reaches outside a source image at any searched shift (a patch
that reaches past the border changes with the shift and pulls it one way).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from mvsself.geometry.warping import project_depth_hypotheses, relative_pose, sample_source
from mvsself.params import LabelShiftParams
from mvsself.types import Camera

__all__ = ["PhotometricShift", "ShiftEstimate", "gray_images", "parabola_minimum", "window_inside", "zncc_cost"]

_CHUNK = 8  # shifts warped at once: bounds memory to a few copies of (chunk, H, W)


@dataclass(frozen=True)
class ShiftEstimate:
    """The chosen shift (scene units, added to every label) and the cost curve it was read from."""

    shift: float
    shifts: list[float]
    cost: list[float]  # mean 1 - ZNCC at each of ``shifts``
    pixels: int  # reference pixels scored, over all views
    at_edge: bool  # the lowest cost lies at the end of the search: the shift is clamped there

    def as_dict(self) -> dict:
        return {
            "shift": self.shift,
            "shifts": self.shifts,
            "cost": self.cost,
            "pixels": self.pixels,
            "at_edge": self.at_edge,
        }


class PhotometricShift(LabelShiftParams):
    """The per-scene shift of :class:`~mvsself.params.LabelShiftParams`."""

    def grid(self, interval: float) -> np.ndarray:
        """The searched shifts (scene units) for cameras whose depth interval is ``interval``."""
        return interval * self.max_shift * np.linspace(-1.0, 1.0, 2 * self.steps + 1)

    def estimate(
        self,
        depths: Mapping[int, np.ndarray],
        images: Mapping[int, np.ndarray],
        cameras: Mapping[int, Camera],
        pairs: Mapping[int, list[tuple[int, float]]],
        interval: float,
        device: torch.device | str = "cpu",
    ) -> ShiftEstimate:
        """The shift of the labels ``depths`` (view -> ``(h, w)``, 0 = no label), from ``images`` (view ->
        ``(H, W, 3)`` in [0, 1]) seen by ``cameras`` (their ``K`` for the images' size) and ranked by ``pairs``."""
        shifts = self.grid(interval)
        offsets = torch.as_tensor(shifts, dtype=torch.float32, device=device)
        gray = gray_images(images, device)
        total, pixels = torch.zeros(len(shifts), dtype=torch.float64, device=device), 0
        for v, depth in sorted(depths.items()):
            sources = [s for s, _ in pairs.get(v, []) if s in gray and s != v][: self.n_src_views]
            if v not in gray or not sources:
                continue
            label = self._at_image_size(torch.as_tensor(depth, device=device).float(), gray[v].shape[-2:])
            cost = self._view_cost(label, offsets, gray, cameras, v, sources, device)
            scored = torch.isfinite(cost).all(0)
            total += cost[:, scored].double().sum(1)
            pixels += int(scored.sum())
        if pixels == 0:
            return ShiftEstimate(0.0, shifts.tolist(), [float("nan")] * len(shifts), 0, False)
        mean = (total / pixels).cpu().numpy()
        return ShiftEstimate(
            parabola_minimum(shifts, mean),
            shifts.tolist(),
            mean.tolist(),
            pixels,
            int(mean.argmin()) in (0, len(shifts) - 1),
        )

    @staticmethod
    def _at_image_size(label: Tensor, size: tuple[int, int]) -> Tensor:
        """``label`` ``(h, w)`` at ``size``, 0 wherever its bilinear footprint touches a pixel without a label."""
        if tuple(label.shape) == tuple(size):
            return label
        up = F.interpolate(label[None, None], size=size, mode="bilinear", align_corners=False)[0, 0]
        holes = F.interpolate((label <= 0).float()[None, None], size=size, mode="bilinear", align_corners=False)
        return torch.where(holes[0, 0] > 0, torch.zeros_like(up), up)

    def _view_cost(
        self,
        label: Tensor,
        offsets: Tensor,
        gray: Mapping[int, Tensor],
        cameras: Mapping[int, Camera],
        v: int,
        sources: list[int],
        device,
    ) -> Tensor:
        """``(D, H, W)``: the mean over ``sources`` of 1 - ZNCC at each shift (NaN: no label, or outside a source)."""
        height, width = label.shape
        K_ref = torch.as_tensor(cameras[v].K, device=device).float()[None]
        ref_T_world = torch.as_tensor(cameras[v].cam_T_world, device=device).float()[None]
        reference = gray[v]
        cost = torch.zeros(len(offsets), height, width, device=device)
        for s in sources:
            K_src = torch.as_tensor(cameras[s].K, device=device).float()[None]
            src_T_ref = relative_pose(ref_T_world, torch.as_tensor(cameras[s].cam_T_world, device=device).float()[None])
            for start in range(0, len(offsets), _CHUNK):
                chunk = offsets[start : start + _CHUNK]
                hypotheses = (label[None] + chunk.view(-1, 1, 1))[None]  # (1, d, H, W)
                uv, _ = project_depth_hypotheses(hypotheses, K_ref, K_src, src_T_ref)
                inside = window_inside(uv, gray[s].shape[-2:], self.window)
                warped = sample_source(gray[s], uv)[0, 0]  # (d, H, W)
                c = zncc_cost(reference[0, 0], warped, self.window)
                cost[start : start + len(chunk)] += torch.where(inside[0], c, torch.nan)
        cost /= len(sources)
        return torch.where(label[None] > 0, cost, torch.nan)


def gray_images(images: Mapping[int, np.ndarray], device: torch.device | str = "cpu") -> dict[int, Tensor]:
    """Each ``(H, W, 3)`` image as the ``(1, 1, H, W)`` mean of its channels, what the ZNCC matches."""
    return {v: torch.as_tensor(image, device=device).float().mean(-1)[None, None] for v, image in images.items()}


def window_inside(uv: Tensor, size: tuple[int, int], window: int) -> Tensor:
    """Whether a pixel's whole ``window``-sized patch falls inside a source image of ``size``: a patch that
    reaches past its border (zeros) would change with the depth and pull it one way."""
    margin, (height, width) = window // 2, size
    u, v = uv[..., 0], uv[..., 1]
    return (u >= margin) & (u <= width - 1 - margin) & (v >= margin) & (v <= height - 1 - margin)


def zncc_cost(reference: Tensor, warped: Tensor, window: int) -> Tensor:
    """1 - ZNCC of ``window``-sized patches of ``reference`` ``(H, W)`` and each of ``warped`` ``(d, H, W)``."""
    radius = window // 2

    def box(x: Tensor) -> Tensor:
        return F.avg_pool2d(x[:, None], window, 1, radius, count_include_pad=False)[:, 0]

    ref = reference[None]
    mean_r, mean_w = box(ref), box(warped)
    var_r, var_w = box(ref * ref) - mean_r**2, box(warped * warped) - mean_w**2
    covariance = box(ref * warped) - mean_r * mean_w
    return 1 - covariance / (var_r.clamp_min(1e-6) * var_w.clamp_min(1e-6)).sqrt()


def parabola_minimum(shifts: np.ndarray, cost: np.ndarray) -> float:
    """The shift of the lowest ``cost`` on the even grid ``shifts``, between grid points by a parabola through it
    and its neighbours; the end of the grid where the lowest cost lies there."""
    i = int(np.argmin(cost))
    if i in (0, len(shifts) - 1):
        return float(shifts[i])
    left, centre, right = cost[i - 1], cost[i], cost[i + 1]
    curvature = left - 2 * centre + right
    step = shifts[1] - shifts[0]
    return float(shifts[i] + (0.5 * step * (left - right) / curvature if curvature > 0 else 0.0))
