"""PFM depth / confidence maps: little-endian float32, rows stored bottom-up.

Header: ``Pf`` (1 channel) or ``PF`` (3 channels), ``width height``, then a scale whose
sign gives the byte order (negative = little-endian).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from mvsself.io.atomic import atomic_write
from mvsself.io.errors import MVSFormatError


def read_pfm(path: str | Path, *, allow_nonfinite: bool = False) -> np.ndarray:
    """Read a PFM as ``(H, W)`` or ``(H, W, 3)`` float32, top row first."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MVSFormatError(path, "PFM file does not exist") from None
    match = re.match(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+(\S+)\s", data)
    if match is None:
        raise MVSFormatError(path, "not a PFM file (expected a 'Pf'/'PF' header, 'width height' and a scale)")
    channels = 3 if match.group(1) == b"PF" else 1
    width, height = int(match.group(2)), int(match.group(3))
    try:
        scale = float(match.group(4))
    except ValueError:
        raise MVSFormatError(path, f"bad PFM scale {match.group(4)!r}") from None
    if scale == 0 or width == 0 or height == 0:
        raise MVSFormatError(path, f"bad PFM header: size {width}x{height}, scale {scale}")
    payload = data[match.end() :]
    expected = width * height * channels * 4
    if len(payload) < expected:
        raise MVSFormatError(
            path, f"truncated: {width}x{height}x{channels} floats need {expected} bytes, got {len(payload)}"
        )
    dtype = "<f4" if scale < 0 else ">f4"
    array = np.frombuffer(payload[:expected], dtype=dtype).astype(np.float32)
    shape = (height, width, 3) if channels == 3 else (height, width)
    array = np.flipud(array.reshape(shape)).copy()
    if not allow_nonfinite and not np.isfinite(array).all():
        bad = int((~np.isfinite(array)).sum())
        raise MVSFormatError(path, f"contains {bad} NaN/inf values")
    return array


def write_pfm(path: str | Path, array: np.ndarray) -> None:
    """Write ``(H, W)`` or ``(H, W, 3)`` floats as a little-endian PFM, atomically."""
    array = np.asarray(array, dtype="<f4")
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] != 3):
        raise ValueError(f"PFM holds (H, W) or (H, W, 3) arrays, got shape {array.shape}")
    header = f"{'PF' if array.ndim == 3 else 'Pf'}\n{array.shape[1]} {array.shape[0]}\n-1\n".encode()
    with atomic_write(path) as f:
        f.write(header)
        f.write(np.ascontiguousarray(np.flipud(array)).tobytes())
