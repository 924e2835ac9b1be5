"""Depth maps at another resolution, read at the new pixels' centres (conventions: ``geometry.cameras``)."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor

# A block whose depths span more than this share of their mean per pixel of its side straddles a depth
# edge (a plane seen at 600 mm in 128x96 spans ~0.5 %/pixel at the steepest ground): no depth there.
MAX_BLOCK_SPREAD = 0.01


def downsample_depth(depth: Tensor, size: tuple[int, int]) -> Tensor:
    """``depth`` ``(B, H, W)`` at ``size`` = (h, w), 0 = no depth.

    Smaller by integer factors (the pyramid's levels, HRR against the training size): each new pixel
    gets the mean of the block it covers where the whole block has depth and spans at most
    ``MAX_BLOCK_SPREAD`` of its depth per pixel of its side -- the depth at the new pixel's centre.
    Nearest neighbour there reads a pixel half an old pixel off that centre (at a factor of 2, a quarter
    of a new pixel in u and v): on the ground of a scene seen from above, a depth biased towards the
    camera. Other sizes: nearest neighbour at the new centres.
    """
    (H, W), (h, w) = depth.shape[-2:], tuple(size)
    if (H, W) == (h, w):
        return depth
    if H % h or W % w or h > H or w > W:
        return F.interpolate(depth.unsqueeze(1), size=size, mode="nearest-exact").squeeze(1)
    block = (H // h, W // w)
    valid = depth.unsqueeze(1) > 0
    full = -F.max_pool2d(-valid.to(depth.dtype), block) > 0  # every pixel of the block has depth
    mean = F.avg_pool2d(depth.unsqueeze(1), block)
    spread = F.max_pool2d(depth.unsqueeze(1), block) + F.max_pool2d(-depth.unsqueeze(1), block)
    keep = full & (spread <= MAX_BLOCK_SPREAD * max(block) * mean)
    return (mean * keep).squeeze(1)


def downsample_mean(values: Tensor, size: tuple[int, int]) -> Tensor:
    """``values`` ``(B, H, W)`` (a per-pixel quantity that is not a depth, such as a label's spread) at
    ``size`` = (h, w): the block mean by integer factors, as :func:`downsample_depth` means depths; other
    sizes: nearest neighbour at the new centres. Where the depth has no value is the caller's to mask."""
    (H, W), (h, w) = values.shape[-2:], tuple(size)
    if (H, W) == (h, w):
        return values
    if H % h or W % w or h > H or w > W:
        return F.interpolate(values.unsqueeze(1), size=size, mode="nearest-exact").squeeze(1)
    return F.avg_pool2d(values.unsqueeze(1), (H // h, W // w)).squeeze(1)
