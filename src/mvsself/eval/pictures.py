"""Pictures a reader looks at instead of numbers: depth, confidence, error maps and clouds (the charts are
:mod:`mvsself.eval.figures`).

All colour maps are OpenCV's; "no value" pixels are black. Images are RGB float in [0, 1] for
:func:`mvsself.io.write_image`.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import torch

from mvsself.geometry.cameras import project, transform_points


def _colour(values: np.ndarray, valid: np.ndarray, colormap: int) -> np.ndarray:
    index = (np.clip(values, 0, 1) * 255).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(index, colormap), cv2.COLOR_BGR2RGB).astype(np.float32) / 255
    rgb[~valid] = 0
    return rgb


def display_range(reference: np.ndarray) -> tuple[float, float]:
    """The depths a depth picture's colours span: the 1st to 99th percentile of ``reference``'s (0 = none)."""
    valid = reference[reference > 0]
    return tuple(np.percentile(valid, (1, 99))) if len(valid) else (0.0, 1.0)


def depth_picture(depth: np.ndarray, depth_range: tuple[float, float]) -> np.ndarray:
    """``(H, W)`` depth (0 = none) in ``depth_range`` -> near yellow, far purple."""
    low, high = depth_range
    return _colour(1 - (depth - low) / max(high - low, 1e-9), depth > 0, cv2.COLORMAP_PLASMA)


def confidence_picture(confidence: np.ndarray) -> np.ndarray:
    return _colour(confidence, np.isfinite(confidence), cv2.COLORMAP_VIRIDIS)


def error_picture(depth: np.ndarray, gt: np.ndarray, max_error: float) -> np.ndarray:
    """``|depth - gt|`` from 0 (dark) to ``max_error`` and above (bright); no ground truth = black."""
    valid = (gt > 0) & (depth > 0)
    return _colour(np.abs(depth - gt) / max_error, valid, cv2.COLORMAP_INFERNO)


def maps_picture(depth: np.ndarray, confidence: np.ndarray, gt: np.ndarray | None, max_error: float) -> np.ndarray:
    """One view's depth, confidence and (with ``gt``) error maps side by side; the depth's colours span the
    1st to 99th percentile of the ground truth's (else the map's own) depths."""
    reference = gt if gt is not None and (gt > 0).any() else depth
    pictures = [depth_picture(depth, display_range(reference)), confidence_picture(confidence)]
    labels = ["depth", "confidence"]
    if gt is not None:
        pictures.append(error_picture(depth, gt, max_error))
        labels.append(f"error (0-{max_error:g})")
    return side_by_side(pictures, labels)


# Points projected and splatted at once by cloud_picture (its memory: 32 bytes a point in front of the camera, plus
# about 100 bytes a point of one chunk).
SPLAT_CHUNK = 1 << 21


def cloud_picture(
    points_world: np.ndarray,
    colors: np.ndarray,
    K: np.ndarray,
    cam_T_world: np.ndarray,
    size: tuple[int, int],
    radius: int = 0,
    chunk: int = SPLAT_CHUNK,
) -> np.ndarray:
    """``(H, W, 3)`` z-buffered splats of a coloured cloud seen by a camera (``size`` = (W, H)).

    Each point covers the ``(2 radius + 1)^2`` pixels around its projection's nearest pixel
    centre; the nearest point wins a pixel (of equally near ones, the first splatted: offsets in order,
    points in order). ``colors`` are uint8 ``(N, 3)``; empty pixels are black. The points are
    projected and splatted ``chunk`` at a time into one z-buffer, so a cloud of tens of millions of
    points (a DTU scan at 1600x1200) needs under a GB, not tens of GB.
    """
    width, height = size
    as_tensor = lambda a: torch.as_tensor(np.asarray(a, np.float64))  # noqa: E731
    cam_T, intrinsics = as_tensor(cam_T_world), as_tensor(K)
    columns, rows, depths, sources = [], [], [], []  # the points in front of the camera, in order
    for start in range(0, len(points_world), chunk):
        uv, z = (
            t.numpy()
            for t in project(transform_points(cam_T, as_tensor(points_world[start : start + chunk])), intrinsics)
        )
        front = np.flatnonzero(z > 0)
        columns.append(np.rint(uv[front, 0]).astype(np.int64))
        rows.append(np.rint(uv[front, 1]).astype(np.int64))
        depths.append(z[front])
        sources.append(front + start)
    cat = lambda parts, dtype: np.concatenate(parts) if parts else np.zeros(0, dtype)  # noqa: E731
    u, v, z, source = cat(columns, np.int64), cat(rows, np.int64), cat(depths, np.float64), cat(sources, np.int64)
    nearest = np.full(height * width, np.inf)
    winner = np.full(height * width, -1, np.int64)
    for di, dj in itertools.product(range(-radius, radius + 1), repeat=2):
        for start in range(0, len(z), chunk):
            e = slice(start, start + chunk)
            j, i = u[e] + dj, v[e] + di
            inside = (j >= 0) & (j < width) & (i >= 0) & (i < height)
            pixel, depth, point = i[inside] * width + j[inside], z[e][inside], source[e][inside]
            order = np.lexsort((depth, pixel))  # by pixel, nearest first, ties in splatting order
            first = order[np.unique(pixel[order], return_index=True)[1]]
            pixel, depth, point = pixel[first], depth[first], point[first]
            nearer = depth < nearest[pixel]  # strictly: of equally near points the first splatted stays
            nearest[pixel[nearer]], winner[pixel[nearer]] = depth[nearer], point[nearer]
    picture = np.zeros((height * width, 3), np.float32)
    hit = winner >= 0
    picture[hit] = colors[winner[hit]] / 255.0
    return picture.reshape(height, width, 3)


def side_by_side(pictures: list[np.ndarray], labels: list[str]) -> np.ndarray:
    """Pictures of one height in a row, each labelled in its top-left corner."""
    panels = []
    for picture, label in zip(pictures, labels, strict=True):
        panel = np.ascontiguousarray((np.clip(picture, 0, 1) * 255).astype(np.uint8))
        cv2.putText(panel, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 2, cv2.LINE_AA)
        cv2.putText(panel, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        panels.append(panel)
    return np.concatenate(panels, axis=1).astype(np.float32) / 255
