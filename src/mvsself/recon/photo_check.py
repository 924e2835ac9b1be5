"""Which labels the photographs contradict, pixel by pixel.

The consistency filter keeps a depth that the views agree on, and a mesh label where the fusion had depths
inherits the fusion's errors at the pixels next to them: at an object's silhouette and at the rims of its holes
the surface Poisson spans there lies behind the object (docs/results.md, "Labels the photographs contradict").
The photographs tell them apart where the views agree on nothing: at the right depth, a reference patch and its
projection into a source view look alike. :class:`PhotometricCheck` scores each labelled pixel's matching cost
(1 - ZNCC over a small window, as :mod:`mvsself.recon.shift`, averaged over the sources that see the patch) at
its label and at depths along its ray over +-``search`` depth intervals, and drops the label where the lowest
cost lies more than ``tolerance`` intervals away and is lower than the label's by more than ``min_gap``. A label
the photographs cannot judge stays: where the cost is flat (no texture) and where no source sees the patch.

The cost is computed on the ``image_set`` images and averaged over each label pixel's footprint there
(area resampling, pixel centres aligned as :func:`~mvsself.geometry.cameras.scale_intrinsics`); the labels are
resampled bilinearly to the images' size where their footprint is labelled, else nearest. Conventions are
:mod:`mvsself.geometry.warping`'s (world->camera extrinsics, z-depth, integer pixel centres).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from mvsself.geometry.warping import project_depth_hypotheses, relative_pose, sample_source
from mvsself.params import LabelCheckParams
from mvsself.recon.shift import window_inside, zncc_cost
from mvsself.types import Camera

__all__ = ["PhotometricCheck"]

_CHUNK = 8  # depths warped at once: bounds memory to a few copies of (chunk, H, W)


class PhotometricCheck(LabelCheckParams):
    """The per-pixel check of :class:`~mvsself.params.LabelCheckParams`."""

    def offsets(self) -> np.ndarray:
        """The displacements scored around each label: pixels along the epipolar lines, 0 the label itself."""
        return self.search * np.linspace(-1.0, 1.0, 2 * self.steps + 1)

    def contradicted(
        self,
        label: np.ndarray,
        view: int,
        gray: Mapping[int, Tensor],
        cameras: Mapping[int, Camera],
        sources: list[int],
        device: torch.device | str = "cpu",
    ) -> np.ndarray:
        """Where the photographs prefer another depth than ``label`` (``(h, w)``, 0 = none) of ``view``: a bool map
        of the label's size. ``gray`` holds ``(1, 1, H, W)`` images in [0, 1] seen by ``cameras`` (their ``K`` for the
        images' size); ``sources`` are the view's best sources, the first ``n_src_views`` of them used."""
        labelled = label > 0
        sources = [s for s in sources if s != view and s in gray][: self.n_src_views]
        if not labelled.any() or not sources:
            return np.zeros(label.shape, bool)
        grid = self.offsets()
        depth = _at_size(torch.as_tensor(label, device=device).float(), gray[view].shape[-2:])
        warps = [_Warp(cameras[view], cameras[s], gray[s], device) for s in sources]
        # the depth step that moves the label's projection one pixel, on average over the sources
        per_pixel = torch.stack([w.pixels_per_depth(depth) for w in warps]).mean(0)
        step = torch.where((depth > 0) & (per_pixel > 0), 1 / per_pixel, torch.nan)
        cost = self._cost(depth, step, torch.as_tensor(grid, dtype=torch.float32, device=device), gray[view], warps)
        cost = _area_mean(cost, label.shape)  # (D, h, w), NaN where no scored pixel
        judged = torch.isfinite(cost).all(0) & torch.as_tensor(labelled, device=device)
        lowest, best = torch.where(judged[None], cost, torch.inf).min(0)
        far = torch.as_tensor(np.abs(grid) > self.tolerance + 1e-9, device=device)[best]
        gap = cost[len(grid) // 2] - lowest
        return (judged & far & (gap > self.min_gap)).cpu().numpy()

    def _cost(self, depth: Tensor, step: Tensor, grid: Tensor, reference: Tensor, warps: list[_Warp]) -> Tensor:
        """``(D, H, W)``: the mean 1 - ZNCC over the sources whose patch lies inside their image, at ``depth`` moved
        by each of ``grid``'s pixels (``step`` scene units each; NaN: no label, or no source sees the patch)."""
        total = torch.zeros(len(grid), *depth.shape, device=depth.device)
        seen = torch.zeros_like(total)
        for warp in warps:
            for start in range(0, len(grid), _CHUNK):
                chunk = grid[start : start + _CHUNK].view(-1, 1, 1)
                hypotheses = (depth[None] + chunk * step[None]).clamp_min(1e-6)  # (d, H, W)
                inside, warped = warp.sample(torch.nan_to_num(hypotheses, nan=1.0), self.window)
                c = zncc_cost(reference[0, 0], warped, self.window)
                total[start : start + len(chunk)] += torch.where(inside, c, 0)
                seen[start : start + len(chunk)] += inside.float()
        cost = total / seen  # NaN where no source saw the patch
        return torch.where(torch.isfinite(step)[None], cost, torch.nan)


class _Warp:
    """A reference camera's pixels at given depths, projected into one source and sampled there."""

    def __init__(self, reference: Camera, source: Camera, image: Tensor, device) -> None:
        self.K_ref = torch.as_tensor(reference.K, device=device).float()[None]
        self.K_src = torch.as_tensor(source.K, device=device).float()[None]
        ref_T_world = torch.as_tensor(reference.cam_T_world, device=device).float()[None]
        self.src_T_ref = relative_pose(ref_T_world, torch.as_tensor(source.cam_T_world, device=device).float()[None])
        self.image = image

    def project(self, depths: Tensor) -> Tensor:
        """``(d, H, W, 2)``: where each pixel at ``depths`` ``(d, H, W)`` lands in the source (pixels)."""
        return project_depth_hypotheses(depths[None], self.K_ref, self.K_src, self.src_T_ref)[0][0]

    def pixels_per_depth(self, depth: Tensor) -> Tensor:
        """``(H, W)``: how far (pixels) a pixel's projection moves in the source per scene unit of its depth."""
        epsilon = 1e-3 * depth.clamp_min(1e-6)
        uv = self.project(torch.stack([depth, depth + epsilon]).clamp_min(1e-6))
        return (uv[1] - uv[0]).norm(dim=-1) / epsilon

    def sample(self, depths: Tensor, window: int) -> tuple[Tensor, Tensor]:
        """Whether each pixel's patch lies inside the source at ``depths`` ``(d, H, W)``, and the source sampled."""
        uv = self.project(depths)[None]
        return window_inside(uv, self.image.shape[-2:], window)[0], sample_source(self.image, uv)[0, 0]


def _at_size(label: Tensor, size: tuple[int, int]) -> Tensor:
    """``label`` ``(h, w)`` at ``size``: bilinear where its footprint is all labelled, nearest elsewhere."""
    if tuple(label.shape) == tuple(size):
        return label
    up = F.interpolate(label[None, None], size=size, mode="bilinear", align_corners=False)[0, 0]
    holes = F.interpolate((label <= 0).float()[None, None], size=size, mode="bilinear", align_corners=False)[0, 0]
    nearest = F.interpolate(label[None, None], size=size, mode="nearest-exact")[0, 0]
    return torch.where(holes > 0, nearest, up)


def _area_mean(cost: Tensor, size: tuple[int, int]) -> Tensor:
    """``cost`` ``(D, H, W)`` averaged over each pixel's footprint at ``size`` ``(h, w)``, its NaNs left out (NaN where
    a footprint has none scored)."""
    if tuple(cost.shape[-2:]) == tuple(size):
        return cost
    finite = torch.isfinite(cost)
    total = F.adaptive_avg_pool2d(torch.where(finite, cost, 0)[None], size)[0]
    count = F.adaptive_avg_pool2d(finite.float()[None], size)[0]
    return torch.where(count > 0, total / count.clamp_min(1e-12), torch.nan)
