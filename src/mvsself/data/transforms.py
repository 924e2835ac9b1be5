"""Resizing images, depth maps and the cameras that go with them (conventions: ``geometry.cameras``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

from mvsself.geometry.cameras import scale_intrinsics
from mvsself.geometry.resample import downsample_depth, downsample_mean
from mvsself.io import MVSFormatError
from mvsself.types import Camera

_ASPECT_TOL = 0.01


def resize_camera(camera: Camera, new_size: tuple[int, int], source: str | Path | None = None) -> Camera:
    """The camera for its image resized to ``new_size`` (width, height); aspect ratios must agree.

    A different aspect ratio means the image was cropped, which a resize cannot undo, so it
    is an error (naming ``source``) rather than a silent distortion.
    """
    if camera.image_size is None:
        raise ValueError("camera has no image size to resize from")
    (w0, h0), (w1, h1) = camera.image_size, new_size
    sx, sy = w1 / w0, h1 / h0
    if abs(sx / sy - 1) > _ASPECT_TOL:
        raise MVSFormatError(
            source or "camera",
            f"cannot resize intrinsics from {w0}x{h0} to {w1}x{h1}: the aspect ratio changes "
            f"({w0 / h0:.4f} vs {w1 / h1:.4f}), so the image was cropped; give matching intrinsics",
        )
    K = scale_intrinsics(torch.from_numpy(camera.K), sx, sy).numpy()
    return replace(camera, K=K, image_size=(w1, h1))


def resize_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Area-average downsampling (bilinear when enlarging) of ``(H, W[, C])`` to ``size`` (width, height)."""
    if (image.shape[1], image.shape[0]) == tuple(size):
        return image
    shrink = size[0] < image.shape[1]
    return cv2.resize(image, tuple(size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(H, W)`` depth (0 = none) at ``size`` (width, height), read at the new pixels' centres.

    Smaller by integer factors: each pixel's block mean, none across a depth edge
    (:func:`~mvsself.geometry.resample.downsample_depth`; nearest neighbour would read a pixel a
    quarter of a new pixel off the centre at a factor of 2). Otherwise nearest neighbour at the new
    centres (never blends depths across an edge).
    """
    (width, height) = tuple(size)
    if (depth.shape[1], depth.shape[0]) == (width, height):
        return depth
    if depth.shape[0] % height == 0 and depth.shape[1] % width == 0 and height < depth.shape[0]:
        block_mean = downsample_depth(torch.from_numpy(np.ascontiguousarray(depth, np.float32))[None], (height, width))
        return block_mean[0].numpy().astype(depth.dtype, copy=False)
    return cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST_EXACT)


def resize_spread(spread: np.ndarray, depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The spread ``(H, W)`` of the depths ``depth`` at ``size`` (width, height), where ``resize_depth`` of
    ``depth`` has a depth (0 elsewhere): the block mean, or nearest neighbour, as ``resize_depth`` reads depths."""
    (width, height) = tuple(size)
    resized = resize_depth(depth, size)
    if (spread.shape[1], spread.shape[0]) != (width, height):
        values = torch.from_numpy(np.ascontiguousarray(spread, np.float32))[None]
        spread = downsample_mean(values, (height, width))[0].numpy()
    return np.where(resized > 0, spread, 0).astype(np.float32)
