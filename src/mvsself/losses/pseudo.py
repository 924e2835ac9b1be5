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

from mvsself.geometry.resample import downsample_depth

KINDS = ("l1", "smooth_l1")


def label_at(label: Tensor, size: tuple[int, int]) -> Tensor:
    """``label`` ``(B, H, W)`` at ``size`` = (H_l, W_l), 0 = no label: :func:`downsample_depth`, the
    depth at each level pixel's centre (no label where its block straddles a depth edge)."""
    return downsample_depth(label, size)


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
