"""Pieces the point-cloud protocols share (:mod:`mvsself.eval.dtu`, :mod:`mvsself.eval.tanks`)."""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree


def kd_tree(points: np.ndarray) -> cKDTree:
    # Sliding-midpoint trees build several times faster on millions of points; queries are as fast.
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


class StageClock:
    """Adds the seconds since the previous call to ``timings[name]`` (nothing when ``timings`` is None)."""

    def __init__(self, timings: dict[str, float] | None) -> None:
        self.timings, self.last = timings, time.perf_counter()

    def __call__(self, name: str) -> None:
        now = time.perf_counter()
        if self.timings is not None:
            self.timings[name] = self.timings.get(name, 0.0) + now - self.last
        self.last = now
