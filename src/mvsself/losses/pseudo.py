"""Depth supervision by labels (paper eq. 1): ``l_pseudo = sum_l mean_valid |D_label^l - D^l|`` (or smooth L1).

The label ``(B, H, W)`` (0 = no label) is resampled to each coarser level by :func:`label_at`: the
mean of each block of pixels a level pixel covers, the depth at its centre; each level's L1 is a mean over
its labelled pixels (the paper writes a sum; the mean keeps levels and image sizes comparable)
and the levels are summed. The same loss on ground-truth depth is the supervised upper bound.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

KINDS = ("l1", "smooth_l1")


# A block whose depths span more than this share of their mean per pixel of its side straddles a depth
# edge (a plane seen at 600 mm in 128x96 spans ~0.5 %/pixel at the steepest ground): no label there.
MAX_BLOCK_SPREAD = 0.01


def label_at(label: Tensor, size: tuple[int, int]) -> Tensor:
    """``label`` ``(B, H, W)`` at ``size`` = (H_l, W_l), 0 = no label.

    Smaller by integer factors (the pyramid's levels): each level pixel gets the mean of the block it
    covers where the whole block is labelled and spans at most ``MAX_BLOCK_SPREAD`` of its depth per
    pixel of its side -- the depth at the level pixel's centre. Nearest neighbour there would pick a
    pixel half a fine pixel off that centre: on the ground of a scene seen from above, a label biased
    towards the camera at every coarse level. Other sizes: nearest neighbour.
    """
    (H, W), (h, w) = label.shape[-2:], tuple(size)
    if (H, W) == (h, w):
        return label
    if H % h or W % w or h > H or w > W:
        return F.interpolate(label.unsqueeze(1), size=size, mode="nearest-exact").squeeze(1)
    block = (H // h, W // w)
    labelled = label.unsqueeze(1) > 0
    full = -F.max_pool2d(-labelled.to(label.dtype), block) > 0  # every pixel of the block labelled
    mean = F.avg_pool2d(label.unsqueeze(1), block)
    spread = F.max_pool2d(label.unsqueeze(1), block) + F.max_pool2d(-label.unsqueeze(1), block)
    keep = full & (spread <= MAX_BLOCK_SPREAD * max(block) * mean)
    return torch.where(keep, mean, torch.zeros_like(mean)).squeeze(1)


class PseudoDepthLoss(nn.Module):
    """``kind="l1"`` (the paper's eq. 1) or ``"smooth_l1"`` (the reference code's training loss,
    ``F.smooth_l1_loss`` with ``beta`` in scene units: quadratic below it, L1 above)."""

    def __init__(self, kind: str = "l1", beta: float = 1.0) -> None:
        super().__init__()
        if kind not in KINDS:
            raise ValueError(f"pseudo-label loss must be one of {KINDS}, got {kind!r}")
        if not beta > 0:
            raise ValueError(f"smooth-L1 beta must be positive, got {beta}")
        self.kind, self.beta = kind, float(beta)

    def forward(self, depths: list[Tensor], label: Tensor) -> dict[str, Tensor]:
        """``depths``: per level ``(B, H_l, W_l)``, level 0 first. Returns ``level<l>`` terms and ``total``."""
        terms: dict[str, Tensor] = {}
        for level, depth in enumerate(depths):
            target = label_at(label.to(depth.dtype), depth.shape[-2:])
            valid = target > 0
            gap = torch.where(valid, depth - target, torch.zeros_like(depth))
            if self.kind == "l1":
                error = gap.abs()
            else:
                error = F.smooth_l1_loss(gap, torch.zeros_like(gap), reduction="none", beta=self.beta)
            terms[f"level{level}"] = error.sum() / valid.sum().clamp_min(1)
        terms["total"] = torch.stack(list(terms.values())).sum()
        terms["labelled"] = (label > 0).float().mean()
        return terms
