"""Surface textures without UV maps: solid (3D) procedural noise, colour a function of the world point, and
photographs laid on by triplanar projection."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mvsself.io import read_image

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


PHOTOS_DIR = Path(__file__).parent / "photos"  # the built-in photographs (README.md there says whence)


def texture_photo_path(name: str | Path) -> Path:
    """The file of the photograph ``name``: a file, or a bare file name of :data:`PHOTOS_DIR`."""
    path = Path(name)
    if not path.is_file() and path.name == str(name):
        path = PHOTOS_DIR / path
    if not path.is_file():
        builtin = sorted(p.name for p in PHOTOS_DIR.glob("*.jpg"))
        raise FileNotFoundError(f"texture photograph {name}: no such file (built-in ones: {builtin})")
    return path


def load_texture_photo(name: str | Path) -> np.ndarray:
    """The photograph ``name`` (:func:`texture_photo_path`) as RGB ``(H, W, 3)`` in [0, 1]."""
    return read_image(texture_photo_path(name))


@dataclass(frozen=True)
class PhotoTexture:
    """A photograph laid on a surface by triplanar projection: each world point takes the photograph at its
    coordinates on the three axis planes, blended by how squarely the surface faces each axis (so no surface is
    streaked), ``scale`` world units a photograph pixel, mirrored beyond its edges; ``offset`` and ``angle``
    place it (world units, radians about z)."""

    photo: np.ndarray  # (H, W, 3) in [0, 1]
    scale: float
    offset: np.ndarray  # (3,)
    angle: float

    def albedo(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.angle), np.sin(self.angle)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        p = (points @ rotation.T + self.offset) / self.scale
        n = np.abs(normals @ rotation.T) ** 4
        weights = n / np.maximum(n.sum(-1, keepdims=True), 1e-12)
        planes = ((1, 2), (0, 2), (0, 1))  # the plane each axis looks at
        return sum(weights[:, [k]] * self._sample(p[:, a], -p[:, b]) for k, (a, b) in enumerate(planes))

    def _sample(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Bilinear samples at pixel coordinates ``(u, v)`` (pixel centres at integers), mirrored past the edges."""
        height, width = self.photo.shape[:2]
        u, v = _mirror(u, width), _mirror(v, height)
        u0, v0 = np.minimum(u.astype(np.int64), width - 2), np.minimum(v.astype(np.int64), height - 2)
        du, dv = (u - u0)[:, None], (v - v0)[:, None]
        top = self.photo[v0, u0] * (1 - du) + self.photo[v0, u0 + 1] * du
        bottom = self.photo[v0 + 1, u0] * (1 - du) + self.photo[v0 + 1, u0 + 1] * du
        return top * (1 - dv) + bottom * dv


def _mirror(t: np.ndarray, size: int) -> np.ndarray:
    """``t`` folded into ``[0, size - 1]`` by mirroring at both ends (period ``2 (size - 1)``)."""
    period = 2 * (size - 1)
    t = np.mod(t, period)
    return np.where(t > size - 1, period - t, t)
