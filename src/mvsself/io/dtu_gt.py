"""DTU evaluation ground truth files: ``ObsMask{N}_10.mat`` and ``Plane{N}.mat``.

``ObsMask`` (a 3D logical voxel grid), ``BB`` (2x3: min and max corner) and ``Res`` (voxel
size) are the variables the official MATLAB scripts load; voxel ``(i, j, k)`` covers the
point ``BB[0] + Res * (i, j, k)`` rounded to the nearest voxel. ``Plane{N}.mat`` holds
``P`` (4x1): points ``x`` with ``P . [x, 1] > 0`` lie above the ground plane.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io

from mvsself.io.atomic import atomic_write
from mvsself.io.errors import MVSFormatError


@dataclass
class ObsMask:
    mask: np.ndarray  # (X, Y, Z) bool
    bbox: np.ndarray  # (2, 3) float, min and max corner
    resolution: float


def _load(path: Path, keys: tuple[str, ...]) -> dict:
    try:
        content = scipy.io.loadmat(str(path))
    except FileNotFoundError:
        raise MVSFormatError(path, "file does not exist") from None
    except (ValueError, TypeError, OSError) as error:
        raise MVSFormatError(path, f"not a readable MATLAB .mat file: {error}") from None
    missing = [k for k in keys if k not in content]
    if missing:
        raise MVSFormatError(
            path, f"missing variables {missing} (found {sorted(k for k in content if not k.startswith('__'))})"
        )
    return content


def read_obs_mask(path: str | Path) -> ObsMask:
    path = Path(path)
    content = _load(path, ("ObsMask", "BB", "Res"))
    mask, bbox, res = np.asarray(content["ObsMask"]).astype(bool), np.asarray(content["BB"], float), content["Res"]
    if mask.ndim != 3 or bbox.shape != (2, 3):
        raise MVSFormatError(path, f"ObsMask must be 3D and BB 2x3, got {mask.shape} and {bbox.shape}")
    return ObsMask(mask, bbox, float(np.asarray(res).ravel()[0]))


def write_obs_mask(path: str | Path, obs: ObsMask) -> None:
    with atomic_write(path) as f:
        scipy.io.savemat(f, {"ObsMask": obs.mask.astype(np.uint8), "BB": obs.bbox, "Res": np.array([[obs.resolution]])})


def read_plane(path: str | Path) -> np.ndarray:
    """The ground plane ``P`` as a (4,) array."""
    path = Path(path)
    plane = np.asarray(_load(path, ("P",))["P"], dtype=np.float64).ravel()
    if plane.shape != (4,) or not np.isfinite(plane).all():
        raise MVSFormatError(path, f"P must be 4 finite numbers, got {plane.tolist()}")
    return plane


def write_plane(path: str | Path, plane: np.ndarray) -> None:
    with atomic_write(path) as f:
        scipy.io.savemat(f, {"P": np.asarray(plane, dtype=np.float64).reshape(4, 1)})
