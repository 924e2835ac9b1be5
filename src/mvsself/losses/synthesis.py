"""Synthesising the reference image from each source view (paper sec. 3.2, eq. 3).

*Probability-based* (the paper's method): warp a source image with every depth hypothesis of a
level -- the image intensity volume ``B`` ``(B, 3, D, H, W)`` -- and take its expectation under
the level's probability volume ``P``: ``I_syn(x) = sum_d B_x(d) P_x(d)``. *Depth warping* (the
paper's ablation): warp the source by the level's regressed depth alone.

Source coordinates come from per-pixel projection of the hypotheses; for the coarsest level's
fronto-parallel planes this is exactly the plane homography of the network's plane sweep.

A synthesised pixel is *valid* when at least ``min_mass`` of its probability (all of it, for
depth warping) projects inside the source image and in front of the source camera.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from mvsself.geometry.warping import project_depth_hypotheses, relative_pose, sample_source

Synthesis = Literal["probability", "depth"]


def inside_image(uv: Tensor, z: Tensor, height: int, width: int) -> Tensor:
    """``(..., 2)`` pixel coordinates that fall on an image of ``height x width`` with ``z > 0``."""
    u, v = uv[..., 0], uv[..., 1]
    return (z > 0) & (u >= -0.5) & (u <= width - 0.5) & (v >= -0.5) & (v <= height - 0.5)


def intensity_volume(
    src_image: Tensor,
    hypotheses: Tensor,
    K_ref: Tensor,
    K_src: Tensor,
    src_T_ref: Tensor,
    K_ref_inv: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """``B`` ``(B, 3, D, H, W)``: the source image seen by each reference pixel at each hypothesis
    ``(B, D, H, W)``, and whether that sample lies on the source image ``(B, D, H, W)``. ``K_ref_inv``:
    ``inv(K_ref)`` if the caller has it."""
    uv, z = project_depth_hypotheses(hypotheses, K_ref, K_src, src_T_ref, K_ref_inv=K_ref_inv)
    return sample_source(src_image, uv), inside_image(uv, z, *src_image.shape[-2:])


def synthesize(
    images: Tensor,
    intrinsics: Tensor,
    extrinsics: Tensor,
    hypotheses: Tensor,
    prob: Tensor | None = None,
    min_mass: float = 0.95,
) -> tuple[Tensor, Tensor]:
    """The reference image synthesised from every source view, and its validity.

    Args:
        images: ``(B, V, 3, H, W)`` this level's images, view 0 the reference.
        intrinsics: ``(B, V, 3, 3)`` for ``H x W``; extrinsics: ``(B, V, 4, 4)`` world->camera.
        hypotheses: ``(B, D, H, W)`` depth hypotheses of the level -- or ``(B, 1, H, W)``, the
            regressed depth, for depth warping (then ``prob`` is ``None``).
        prob: ``(B, D, H, W)`` probability volume (softmax over ``D``), or ``None``.
        min_mass: share of the probability that must land inside the source.

    Returns:
        ``(B, V-1, 3, H, W)`` synthesised images and ``(B, V-1, H, W)`` bool validity.
    """
    synthesized, valid = [], []
    K_ref, K_ref_inv = intrinsics[:, 0], torch.linalg.inv(intrinsics[:, 0])  # once for all the sources
    for i in range(1, images.shape[1]):
        src_T_ref = relative_pose(extrinsics[:, 0], extrinsics[:, i])
        volume, inside = intensity_volume(images[:, i], hypotheses, K_ref, intrinsics[:, i], src_T_ref, K_ref_inv)
        if prob is None:
            synthesized.append(volume[:, :, 0])
            valid.append(inside[:, 0])
        else:
            synthesized.append((volume * prob.unsqueeze(1)).sum(dim=2))
            valid.append((inside.to(prob.dtype) * prob).sum(dim=1).detach() >= min_mass)
    return torch.stack(synthesized, dim=1), torch.stack(valid, dim=1)
