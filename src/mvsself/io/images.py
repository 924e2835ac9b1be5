"""Images and masks (PNG / JPEG) through OpenCV; pixels as float32 RGB in [0, 1]."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from mvsself.io.atomic import atomic_path
from mvsself.io.errors import MVSFormatError


def _read(path: Path, flags: int, expected_size: tuple[int, int] | None) -> np.ndarray:
    if not path.is_file():
        raise MVSFormatError(path, "image file does not exist")
    image = cv2.imread(str(path), flags)
    if image is None:
        raise MVSFormatError(path, "cannot decode the image (corrupt, truncated or not an image)")
    if expected_size is not None and (image.shape[1], image.shape[0]) != tuple(expected_size):
        raise MVSFormatError(
            path, f"image is {image.shape[1]}x{image.shape[0]}, expected {expected_size[0]}x{expected_size[1]}"
        )
    return image


def read_image(path: str | Path, expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """``(H, W, 3)`` float32 RGB in [0, 1]; ``expected_size`` is (width, height)."""
    image = _read(Path(path), cv2.IMREAD_COLOR, expected_size)
    scale = 65535.0 if image.dtype == np.uint16 else 255.0
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB).astype(np.float32) / scale


def image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) of an image file."""
    image = _read(Path(path), cv2.IMREAD_UNCHANGED, None)
    return image.shape[1], image.shape[0]


def read_mask(path: str | Path, image_wh: tuple[int, int] | None = None) -> np.ndarray:
    """``(H, W)`` bool at the file's own size, True where the mask is > 127.

    ``image_wh``: (width, height) of the image it masks. A mask may be stored at another size
    (DTU's are often full resolution), but it must have the image's aspect ratio, to a pixel.
    """
    mask = _read(Path(path), cv2.IMREAD_GRAYSCALE, None)
    if image_wh is not None:
        (W, H), (h, w) = image_wh, mask.shape
        if abs(h - w * H / W) > 1.0:
            raise MVSFormatError(
                path, f"mask is {w}x{h}, which is not the aspect ratio of its {W}x{H} image (another crop?)"
            )
    return mask > 127


def write_image(path: str | Path, image: np.ndarray) -> None:
    """Write float RGB in [0, 1] ``(H, W, 3)``, or a gray / bool ``(H, W)``, as 8-bit, atomically."""
    image = np.asarray(image)
    if image.dtype == bool:
        image = image.astype(np.uint8) * 255
    elif image.dtype != np.uint8:
        image = (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    path = Path(path)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise OSError(f"{path}: OpenCV could not write the image")
