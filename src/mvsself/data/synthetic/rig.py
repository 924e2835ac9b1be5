"""The camera rig: positions on a spherical cap looking at the object, like DTU's robot arm.

All scans share one rig (as in DTU, where the robot repeats the same positions), so one
``Cameras/`` folder and one ``pair.txt`` serve every scan.
"""

from __future__ import annotations

import math

import numpy as np

from mvsself.geometry.view_selection import view_selection_scores  # noqa: F401  (moved there; kept for old imports)


def look_at(center: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """World->camera 4x4 of a camera at ``center`` looking at ``target`` (x right, y down, z forward)."""
    forward = target - center
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    cam_T_world = np.eye(4)
    cam_T_world[:3, :3] = R
    cam_T_world[:3, 3] = -R @ center
    return cam_T_world


def cap_positions(
    n_views: int,
    distance: float,
    elevation_deg: tuple[float, float],
    azimuth_span_deg: float,
    target: np.ndarray,
    rng: np.random.Generator,
    jitter: float,
) -> np.ndarray:
    """``(n_views, 3)`` camera centres in rows of constant elevation, visited in serpentine order."""
    n_rows = max(2, round(math.sqrt(n_views / 2.5)))
    elevations = np.radians(np.linspace(elevation_deg[1], elevation_deg[0], n_rows))
    weights = np.cos(elevations)  # keep the angular spacing even: fewer views on the higher rows
    counts = np.maximum(1, np.floor(weights / weights.sum() * n_views)).astype(int)
    while counts.sum() < n_views:
        counts[np.argmax(weights / counts)] += 1
    while counts.sum() > n_views:
        counts[np.argmax(counts)] -= 1
    centers = []
    for row, (elevation, count) in enumerate(zip(elevations, counts, strict=True)):
        half = math.radians(azimuth_span_deg) / 2 * (0.6 + 0.4 * math.cos(elevation))
        azimuths = np.linspace(-half, half, count) if count > 1 else np.zeros(1)
        if row % 2:
            azimuths = azimuths[::-1]
        for azimuth in azimuths:
            r = distance * (1 + jitter * rng.uniform(-1, 1))
            direction = np.array(
                [math.sin(azimuth) * math.cos(elevation), -math.cos(azimuth) * math.cos(elevation), math.sin(elevation)]
            )
            centers.append(target + r * direction)
    return np.array(centers)
