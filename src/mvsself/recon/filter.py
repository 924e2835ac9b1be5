"""Multi-view consistency filtering of depth maps (pseudo labels and test-time fusion share it).

A pixel ``x`` of view ``i`` is kept iff more than ``n_min`` of its neighbour views ``j`` agree
with it, ``r_ji(x) <= r_max`` (paper sec. 3.3; see :mod:`mvsself.geometry.consistency`), and,
when asked, its photometric confidence is at least ``min_confidence`` (the reference fusion
used 0.8). ``r_max`` is in scene units, or a fraction of ``D_i(x)`` with ``relative=True`` (for
scenes without metric units, e.g. Tanks and Temples).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from mvsself.geometry.consistency import reprojection_error


@dataclass(frozen=True)
class ConsistencyFilter:
    r_max: float = 2.0
    n_min: int = 2
    relative: bool = False
    # Neighbours of a view: its best `n_neighbors` source views in pair.txt (null = every other view).
    n_neighbors: int | None = 10
    min_confidence: float | None = None
    # Source views compared at once (bounds memory: about 60 bytes per reference pixel and view).
    chunk_views: int = 4

    def __post_init__(self) -> None:
        if not self.r_max > 0:
            raise ValueError(f"r_max must be positive, got {self.r_max}")
        if self.n_min < 0:
            raise ValueError(f"n_min must be >= 0, got {self.n_min}")
        if self.n_neighbors is not None and self.n_neighbors < 1:
            raise ValueError(f"n_neighbors must be >= 1 or null, got {self.n_neighbors}")
        if self.min_confidence is not None and not 0 <= self.min_confidence <= 1:
            raise ValueError(f"min_confidence must be in [0, 1] or null, got {self.min_confidence}")

    def neighbours(self, pairs: dict[int, list[tuple[int, float]]], view: int, available) -> list[int]:
        """The views ``view`` is checked against: its best ``n_neighbors`` sources, or every other view."""
        if self.n_neighbors is None:
            return [u for u in sorted(pairs) if u != view and u in available]
        return [s for s, _ in pairs[view] if s in available][: self.n_neighbors]

    def consistent_views(
        self,
        depth_ref: Tensor,
        K_ref: Tensor,
        ref_T_world: Tensor,
        depth_src: Tensor,
        K_src: Tensor,
        src_T_world: Tensor,
    ) -> Tensor:
        """``(H, W)`` int: how many of the ``N`` source views (shapes as in ``reprojection_error``) agree."""
        count = torch.zeros(depth_ref.shape, dtype=torch.int32, device=depth_ref.device)
        for s in range(0, depth_src.shape[0], self.chunk_views):
            e = slice(s, s + self.chunk_views)
            error, valid = reprojection_error(depth_ref, K_ref, ref_T_world, depth_src[e], K_src[e], src_T_world[e])
            limit = self.r_max * depth_ref if self.relative else self.r_max
            count += (valid & (error <= limit)).sum(0, dtype=torch.int32)
        return count

    def keep(self, count: Tensor, confidence: Tensor | None = None) -> Tensor:
        """``(H, W)`` bool from :meth:`consistent_views` counts and an optional confidence map."""
        kept = count > self.n_min
        if self.min_confidence is not None:
            if confidence is None:
                raise ValueError("min_confidence is set but no confidence map was given")
            kept &= confidence >= self.min_confidence
        return kept

    def kept_pixels(
        self,
        view: int,
        maps: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]],
        pairs: dict[int, list[tuple[int, float]]],
        device: torch.device | str = "cpu",
    ) -> np.ndarray:
        """``(H, W)`` bool of ``view`` among ``maps`` = ``{view: (depth, K, cam_T_world, confidence)}`` (numpy).

        Compared on ``device`` with the view's :meth:`neighbours` in ``maps``; none = nothing kept.
        """
        depth, K, cam_T_world, confidence = maps[view]
        neighbours = self.neighbours(pairs, view, maps)
        if not neighbours:
            return np.zeros(depth.shape, bool)
        as_tensor = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device=device, dtype=torch.float32)  # noqa: E731
        count = self.consistent_views(
            as_tensor(depth),
            as_tensor(K),
            as_tensor(cam_T_world),
            torch.stack([as_tensor(maps[s][0]) for s in neighbours]),
            torch.stack([as_tensor(maps[s][1]) for s in neighbours]),
            torch.stack([as_tensor(maps[s][2]) for s in neighbours]),
        )
        return self.keep(count, None if confidence is None else as_tensor(confidence)).cpu().numpy()
