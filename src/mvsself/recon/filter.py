"""Multi-view depth fusion: the one primitive that pseudo labels and test-time fusion share.

A pixel ``x`` of view ``i`` with depth ``D_i(x)`` is checked against each of its neighbour views
``j`` (:func:`~mvsself.geometry.consistency.reproject`: ``x`` projects to ``x_j`` in view ``j``,
whose depth there, brought back into view ``i``, has z-depth ``d_ji(x)`` and lands at pixel
``x'``). View ``j`` *agrees* when every test that is switched on passes:

* ``r_max`` (paper sec. 3.3): the depth re-projection error ``|D_i(x) - d_ji(x)| <= r_max``, in
  scene units, or a fraction of ``D_i(x)`` with ``relative=True`` (scenes without metric units), or with
  ``unit="interval"`` in the scene's depth intervals (:meth:`~mvsself.params.ConsistencyParams.for_scene` gives
  the filter of a scene, in its scene units: the filter checks nothing in intervals itself);
* ``pixel_max`` (MVSNet's fusion: 1 px): the pixel re-projection distance ``|x - x'| <= pixel_max``;
* ``disparity_max`` (fusibile, used by the reference CVP-MVSNet: 0.13 px): the disparity
  difference ``f b |1 / D_i(x) - 1 / d_ji(x)| <= disparity_max`` with ``f`` the reference focal
  length in pixels and ``b`` the distance between the two camera centres.

``x`` is kept when more than ``n_min`` views agree, among its best ``n_neighbors`` sources of
``pair.txt`` (``None``: every other view), and, when asked, its photometric confidence is at
least ``min_confidence`` (the reference: 0.8). A kept pixel's fused depth is ``D_i(x)``, or with
``average=True`` the mean of ``D_i(x)`` and the agreeing ``d_ji(x)``: the average of the
consistent matches along the reference ray (as MVSNet's fusion averages them), so noise that
the views do not share falls by about ``sqrt(1 + agreeing)``. The *spread* of a kept pixel is the
standard deviation of those depths, ``D_i(x)`` and the agreeing ``d_ji(x)`` (population: zero when they
are equal; KD-MVS's ``sigma`` of its soft labels). With ``unique=True`` the views
of a scene are fused in order and a pixel that an earlier view's kept pixel was matched with
(the source pixel nearest ``x_j``) is not emitted again (fusibile: each pixel used once), so a
surface seen by many views is not stacked many times over.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from mvsself.geometry.cameras import camera_centers, pixel_grid
from mvsself.geometry.consistency import reproject
from mvsself.params import ConsistencyParams

# {view: (depth (H, W), K (3, 3), cam_T_world (4, 4), confidence (H, W) or None)}, numpy
DepthMaps = dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]]
Pairs = dict[int, list[tuple[int, float]]]


@dataclass
class FusedView:
    """One view's result: ``depth`` (H, W) fused depth where emitted (0 elsewhere), ``consistent``
    (H, W) bool where the checks passed (before ``unique`` removed pixels used already), ``spread`` (H, W)
    the agreeing depths' standard deviation where emitted (0 elsewhere; scene units)."""

    depth: np.ndarray
    consistent: np.ndarray
    spread: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.spread is None:
            self.spread = np.zeros(self.depth.shape, np.float32)

    @property
    def emitted(self) -> np.ndarray:
        return self.depth > 0


class ConsistencyFilter(ConsistencyParams):
    """The consistency test and fusion of :class:`~mvsself.params.ConsistencyParams` on depth maps."""

    def neighbours(self, pairs: Pairs, view: int, available) -> list[int]:
        """The views ``view`` is checked against: its best ``n_neighbors`` sources, or every other view."""
        if self.n_neighbors is None:
            return [u for u in sorted(pairs) if u != view and u in available]
        return [s for s, _ in pairs.get(view, []) if s in available][: self.n_neighbors]

    def agreement(
        self,
        depth_ref: Tensor,
        K_ref: Tensor,
        ref_T_world: Tensor,
        depth_src: Tensor,
        K_src: Tensor,
        src_T_world: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Which of the ``N`` source views agree with each reference pixel (shapes as in ``reproject``).

        Returns ``agree`` ``(N, H, W)`` bool, ``d_ji`` ``(N, H, W)`` and ``x_j`` ``(N, H, W, 2)``.
        """
        if self.unit != "scene":
            raise ValueError(f"r_max is in {self.unit} units: check with this filter's for_scene(interval)")
        agree, depth_back, uv_src = [], [], []
        center_ref = camera_centers(ref_T_world)
        for s in range(0, depth_src.shape[0], self.chunk_views):
            e = slice(s, s + self.chunk_views)
            r = reproject(depth_ref, K_ref, ref_T_world, depth_src[e], K_src[e], src_T_world[e])
            ok = r.valid
            if self.r_max is not None:
                limit = self.r_max * depth_ref if self.relative else self.r_max
                ok = ok & ((depth_ref - r.depth).abs() <= limit)
            if self.pixel_max is not None:
                distance = (r.uv_ref - pixel_grid(*depth_ref.shape, like=depth_ref)).norm(dim=-1)
                ok = ok & (distance <= self.pixel_max)
            if self.disparity_max is not None:
                baseline = (camera_centers(src_T_world[e]) - center_ref).norm(dim=-1).view(-1, 1, 1)
                tiny = torch.finfo(depth_ref.dtype).tiny
                inverse_gap = (1 / depth_ref.clamp_min(tiny) - 1 / r.depth.clamp_min(tiny)).abs()
                ok = ok & (K_ref[0, 0] * baseline * inverse_gap <= self.disparity_max)
            agree.append(ok)
            depth_back.append(r.depth)
            uv_src.append(r.uv_src)
        return torch.cat(agree), torch.cat(depth_back), torch.cat(uv_src)

    def consistent_views(self, depth_ref, K_ref, ref_T_world, depth_src, K_src, src_T_world) -> Tensor:
        """``(H, W)`` int: how many of the ``N`` source views agree."""
        agree, _, _ = self.agreement(depth_ref, K_ref, ref_T_world, depth_src, K_src, src_T_world)
        return agree.sum(0, dtype=torch.int32)

    def keep(self, count: Tensor, confidence: Tensor | None = None) -> Tensor:
        """``(H, W)`` bool from :meth:`consistent_views` counts and an optional confidence map."""
        kept = count > self.n_min
        if self.min_confidence is not None:
            if confidence is None:
                raise ValueError("min_confidence is set but no confidence map was given")
            kept &= confidence >= self.min_confidence
        return kept

    def fuse_view(
        self,
        view: int,
        maps: DepthMaps,
        pairs: Pairs,
        device: torch.device | str = "cpu",
        used: dict[int, np.ndarray] | None = None,
    ) -> FusedView:
        """``view`` among ``maps``, checked on ``device`` with its :meth:`neighbours` (none: nothing kept).

        With ``used`` (``{view: (H, W) bool}``, see ``unique``): pixels of ``view`` marked there are
        not emitted, and the source pixels that the emitted ones were matched with are marked.
        """
        depth, K, cam_T_world, confidence = maps[view]
        neighbours = self.neighbours(pairs, view, maps)
        if not neighbours:
            return FusedView(np.zeros(depth.shape, np.float32), np.zeros(depth.shape, bool))
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device=device, dtype=torch.float32)  # noqa: E731
        depth_ref = t(depth)
        agree, depth_back, uv_src = self.agreement(
            depth_ref,
            t(K),
            t(cam_T_world),
            torch.stack([t(maps[s][0]) for s in neighbours]),
            torch.stack([t(maps[s][1]) for s in neighbours]),
            torch.stack([t(maps[s][2]) for s in neighbours]),
        )
        count = agree.sum(0, dtype=torch.int32)
        consistent = self.keep(count, None if confidence is None else t(confidence))
        emitted = consistent
        if used is not None and view in used:
            emitted = emitted & ~torch.from_numpy(used[view]).to(device)
        mean = (depth_ref + (depth_back * agree).sum(0)) / (1 + count)
        fused = mean if self.average else depth_ref
        squares = (depth_ref - mean).square() + ((depth_back - mean).square() * agree).sum(0)
        spread = (squares / (1 + count)).sqrt()
        if used is not None:
            matched = agree & emitted
            for k, s in enumerate(neighbours):
                h, w = maps[s][0].shape
                uv = uv_src[k][matched[k]].round().long().cpu().numpy()
                marks = used.setdefault(s, np.zeros((h, w), bool))
                marks[uv[:, 1].clip(0, h - 1), uv[:, 0].clip(0, w - 1)] = True
        out, spread = (torch.where(emitted, x, torch.zeros_like(x)).cpu().numpy() for x in (fused, spread))
        return FusedView(out.astype(np.float32), consistent.cpu().numpy(), spread.astype(np.float32))

    def fuse_scene(
        self, maps: DepthMaps, pairs: Pairs, device: torch.device | str = "cpu", views: Iterable[int] | None = None
    ) -> dict[int, FusedView]:
        """Every view of ``views`` (default: all of ``maps``) in ascending order (``unique`` depends on it)."""
        used: dict[int, np.ndarray] | None = {} if self.unique else None
        return {v: self.fuse_view(v, maps, pairs, device, used) for v in sorted(maps if views is None else views)}
