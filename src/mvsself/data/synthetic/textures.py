"""Solid (3D) procedural textures: colour is a function of the world point, so no UV maps."""

from __future__ import annotations

import numpy as np

_TABLE_SIZE = 256


def value_noise(points: np.ndarray, seed: int, scale: float, octaves: int = 4) -> np.ndarray:
    """Fractal value noise in [0, 1] at world ``points`` ``(N, 3)``; features about ``scale`` units wide."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(_TABLE_SIZE)
    values = rng.random(_TABLE_SIZE).astype(np.float32)
    points = points.astype(np.float32)
    total = np.zeros(len(points), dtype=np.float32)
    weight_sum = 0.0
    for octave in range(octaves):
        p = points / (scale / 2**octave) + 17.0 * octave
        cell = np.floor(p).astype(np.int32)
        f = p - cell
        f = f * f * (3.0 - 2.0 * f)  # smoothstep: continuous gradient across cells
        acc = np.zeros(len(points), dtype=np.float32)
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    c = cell + np.array([dx, dy, dz], dtype=np.int32)
                    h = perm[(perm[(perm[c[:, 0] % _TABLE_SIZE] + c[:, 1]) % _TABLE_SIZE] + c[:, 2]) % _TABLE_SIZE]
                    w = (
                        (f[:, 0] if dx else 1 - f[:, 0])
                        * (f[:, 1] if dy else 1 - f[:, 1])
                        * (f[:, 2] if dz else 1 - f[:, 2])
                    )
                    acc += w * values[h]
        amplitude = 0.5**octave
        total += amplitude * acc
        weight_sum += amplitude
    return total / weight_sum


def palette_color(t: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """Map ``t`` in [0, 1] ``(N,)`` through a piecewise-linear palette ``(P, 3)`` -> ``(N, 3)``."""
    x = np.clip(t, 0.0, 1.0) * (len(palette) - 1)
    i = np.minimum(x.astype(np.int64), len(palette) - 2)
    w = (x - i)[:, None]
    return palette[i] * (1 - w) + palette[i + 1] * w
