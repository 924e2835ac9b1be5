"""MVSNet camera files (``*_cam.txt``).

::

    extrinsic
    r11 r12 r13 t1        <- 4x4 world->camera
    ...
    0 0 0 1

    intrinsic
    fx 0 cx               <- 3x3 K for the image size the file was written for
    0 fy cy
    0 0 1

    depth_min depth_interval [depth_num [depth_max]]
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mvsself.io.atomic import atomic_write
from mvsself.io.errors import MVSFormatError
from mvsself.types import Camera

_ROTATION_TOL = 1e-3


def _numbers(path: Path, lineno: int, text: str, count: int | tuple[int, ...], what: str) -> list[float]:
    counts = (count,) if isinstance(count, int) else count
    try:
        values = [float(x) for x in text.split()]
    except ValueError:
        raise MVSFormatError(path, f"expected {what} (numbers), got {text.strip()!r}", lineno) from None
    if len(values) not in counts:
        expected = " or ".join(str(c) for c in counts)
        raise MVSFormatError(
            path, f"expected {expected} numbers for {what}, got {len(values)}: {text.strip()!r}", lineno
        )
    if not all(math.isfinite(v) for v in values):
        raise MVSFormatError(path, f"{what} contains NaN or inf: {text.strip()!r}", lineno)
    return values


def read_cam_file(path: str | Path) -> Camera:
    """Parse and validate a camera file; errors name the file and the line."""
    path = Path(path)
    try:
        raw = path.read_text()
    except FileNotFoundError:
        raise MVSFormatError(path, "camera file does not exist") from None
    except UnicodeDecodeError:
        raise MVSFormatError(path, "camera file is not text") from None
    lines = [(i + 1, line) for i, line in enumerate(raw.splitlines()) if line.strip()]

    def expect_header(k: int, name: str) -> None:
        if k >= len(lines):
            raise MVSFormatError(path, f"file ends before the {name!r} block (truncated?)")
        lineno, text = lines[k]
        if text.strip().lower() != name:
            raise MVSFormatError(path, f"expected the line {name!r}, got {text.strip()!r}", lineno)

    def rows(start: int, n: int, width: int, what: str) -> np.ndarray:
        if start + n > len(lines):
            raise MVSFormatError(path, f"file ends inside the {what} (truncated?)")
        return np.array([_numbers(path, *lines[start + r], width, f"{what} row {r + 1}") for r in range(n)])

    expect_header(0, "extrinsic")
    cam_T_world = rows(1, 4, 4, "extrinsic matrix")
    expect_header(5, "intrinsic")
    K = rows(6, 3, 3, "intrinsic matrix")
    if len(lines) < 10:
        raise MVSFormatError(path, "missing the depth line 'depth_min depth_interval [depth_num [depth_max]]'")
    depth_lineno, depth_text = lines[9]
    depth = _numbers(path, depth_lineno, depth_text, (1, 2, 3, 4), "depth range")
    if len(depth) == 1:
        raise MVSFormatError(path, "the depth line needs at least depth_min and depth_interval", depth_lineno)

    if not np.allclose(cam_T_world[3], [0, 0, 0, 1], atol=1e-6):
        raise MVSFormatError(path, f"extrinsic bottom row must be 0 0 0 1, got {cam_T_world[3].tolist()}", lines[4][0])
    R = cam_T_world[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=_ROTATION_TOL) or np.linalg.det(R) < 0:
        raise MVSFormatError(
            path, "extrinsic rotation is not orthonormal with det +1 (is it world->camera?)", lines[1][0]
        )
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise MVSFormatError(
            path, f"intrinsic matrix must be [[fx,s,cx],[0,fy,cy],[0,0,1]] with fx,fy>0, got {K.tolist()}", lines[6][0]
        )
    depth_min, depth_interval = depth[0], depth[1]
    if depth_min <= 0 or depth_interval <= 0:
        raise MVSFormatError(
            path, f"depth_min and depth_interval must be positive, got {depth_min}, {depth_interval}", depth_lineno
        )
    depth_num = int(depth[2]) if len(depth) >= 3 else None
    if depth_num is not None and (depth_num < 1 or depth_num != depth[2]):
        raise MVSFormatError(path, f"depth_num must be a positive integer, got {depth[2]}", depth_lineno)
    depth_max = depth[3] if len(depth) == 4 else None
    if depth_max is not None and depth_max <= depth_min:
        raise MVSFormatError(path, f"depth_max {depth_max} must exceed depth_min {depth_min}", depth_lineno)
    return Camera(
        K=K,
        cam_T_world=cam_T_world,
        depth_min=depth_min,
        depth_interval=depth_interval,
        depth_num=depth_num,
        depth_max_file=depth_max,
    )


def write_cam_file(path: str | Path, camera: Camera) -> None:
    """Write a camera file atomically (all four depth values when known)."""
    depth = [camera.depth_min, camera.depth_interval]
    if camera.depth_num is not None:
        depth.append(camera.depth_num)
        if camera.depth_max_file is not None:
            depth.append(camera.depth_max_file)
    lines = ["extrinsic"]
    lines += [" ".join(f"{v:.10g}" for v in row) for row in camera.cam_T_world]
    lines += ["", "intrinsic"]
    lines += [" ".join(f"{v:.10g}" for v in row) for row in camera.K]
    lines += ["", " ".join(f"{v:.10g}" if isinstance(v, float) else str(v) for v in depth), ""]
    with atomic_write(path, "w") as f:
        f.write("\n".join(lines))
