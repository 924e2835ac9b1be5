"""Depth supervision by labels (paper eq. 1): ``l_pseudo = sum_l mean_valid |D_label^l - D^l|`` (or smooth L1).

The label ``(B, H, W)`` (0 = no label) is resampled to each coarser level by :func:`label_at`: the
mean of each block of pixels a level pixel covers, the depth at its centre; each level's L1 is a mean over
its labelled pixels (the paper writes a sum; the mean keeps levels and image sizes comparable)
and the levels are summed. The same loss on ground-truth depth is the supervised upper bound.

Labels with a spread ``s`` (scene units, :mod:`mvsself.pseudo.strategies`) are trained with a per-pixel
scale ``sigma = sqrt(s^2 + min_spread^2)`` (``min_spread`` keeps agreeing views from giving an infinite
weight), by one of:

* ``weighted_l1``, the L1 weighted by ``min_spread / sigma`` (1 where the views agree exactly; U-MVS weights
  its pseudo supervision by uncertainty so);
* ``gaussian_nll``, the negative log-likelihood of the depth under a Gaussian at the label with spread
  ``sigma``: ``(D - D_label)^2 / (2 sigma^2) + log sigma`` (the soft labels; KD-MVS matches the student's
  distribution to such a Gaussian by a KL divergence). Its gradient vanishes at the label and is
  ``(D - D_label) / sigma^2`` beside it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mvsself.geometry.resample import downsample_depth, downsample_mean

KINDS = ("l1", "smooth_l1", "weighted_l1", "gaussian_nll")
SPREAD_KINDS = ("weighted_l1", "gaussian_nll")  # the kinds that need labels with a spread


def label_at(label: Tensor, size: tuple[int, int]) -> Tensor:
    """``label`` ``(B, H, W)`` at ``size`` = (H_l, W_l), 0 = no label: :func:`downsample_depth`, the
    depth at each level pixel's centre (no label where its block straddles a depth edge)."""
    return downsample_depth(label, size)


def unlabelled_pixels(label: Tensor, depths: list[Tensor]) -> list[Tensor]:
    """Per level of ``depths`` (``(B, H_l, W_l)``), the bool pixels :func:`label_at` gives no label."""
    return [label_at(label.to(depth.dtype), depth.shape[-2:]) == 0 for depth in depths]


class PseudoDepthLoss(nn.Module):
    """``kind="l1"`` (the paper's eq. 1), ``"smooth_l1"`` (the reference code's training loss,
    ``F.smooth_l1_loss`` with ``beta`` in scene units: quadratic below it, L1 above), or one of the
    ``SPREAD_KINDS`` for labels with a spread (``min_spread`` in scene units)."""

    def __init__(self, kind: str = "l1", beta: float = 1.0, min_spread: float = 0.5) -> None:
        super().__init__()
        if kind not in KINDS:
            raise ValueError(f"pseudo-label loss must be one of {KINDS}, got {kind!r}")
        if not beta > 0:
            raise ValueError(f"smooth-L1 beta must be positive, got {beta}")
        if not min_spread > 0:
            raise ValueError(f"min_spread must be positive (scene units), got {min_spread}")
        self.kind, self.beta, self.min_spread = kind, float(beta), float(min_spread)

    @property
    def needs_spread(self) -> bool:
        return self.kind in SPREAD_KINDS

    def forward(self, depths: list[Tensor], label: Tensor, spread: Tensor | None = None) -> dict[str, Tensor]:
        """``depths``: per level ``(B, H_l, W_l)``, level 0 first; ``spread`` ``(B, H, W)`` beside ``label``
        (the ``SPREAD_KINDS`` only). Returns ``level<l>`` terms and ``total``."""
        if self.needs_spread and spread is None:
            raise ValueError(
                f"the {self.kind} loss needs labels with a spread (pseudo/labels=soft, or pseudo.labels.spread=true); "
                "these labels have none"
            )
        terms: dict[str, Tensor] = {}
        for level, depth in enumerate(depths):
            target = label_at(label.to(depth.dtype), depth.shape[-2:])
            valid = target > 0
            gap = torch.where(valid, depth - target, torch.zeros_like(depth))
            if self.kind == "l1":
                error = gap.abs()
            elif self.kind == "smooth_l1":
                error = F.smooth_l1_loss(gap, torch.zeros_like(gap), reduction="none", beta=self.beta)
            else:
                level_spread = downsample_mean(spread.to(depth.dtype), depth.shape[-2:])
                sigma = torch.sqrt(level_spread.square() + self.min_spread**2)
                if self.kind == "weighted_l1":
                    error = gap.abs() * (self.min_spread / sigma)
                else:
                    error = torch.where(valid, 0.5 * (gap / sigma).square() + sigma.log(), torch.zeros_like(gap))
            terms[f"level{level}"] = error.sum() / valid.sum().clamp_min(1)
        terms["total"] = torch.stack(list(terms.values())).sum()
        terms["labelled"] = (label > 0).float().mean()
        return terms
