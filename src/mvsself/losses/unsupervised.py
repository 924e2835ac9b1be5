"""The unsupervised image-synthesis loss ``l_syn = a1 l_g + a2 l_ssim + a3 l_p + a4 l_s`` (paper eq. 4).

Every term is summed over the pyramid levels and averaged over the source views; the
photometric terms are means over the valid pixels of each synthesised image (sources with no
valid pixel are left out), the smoothness term a mean over all reference pixels.

``best_k`` (off by default, as in the paper) is the occlusion-robust aggregation of the
unsupervised-MVS literature: at each pixel only the ``k`` source views with the lowest
photometric error count, so a source that cannot see the pixel does not pull the depth.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
from torch import Tensor, nn

from mvsself.losses.perceptual import VGGPerceptual
from mvsself.losses.photometric import gradient_error, gradient_valid, smoothness, ssim_error, window_valid
from mvsself.losses.synthesis import Synthesis, synthesize

TERMS = ("gradient", "ssim", "perceptual", "smoothness")


def masked_source_mean(error: Tensor, valid: Tensor) -> Tensor:
    """Mean of ``error`` ``(B, N, H, W)`` over each source's valid pixels, then over the sources with any."""
    weight = valid.to(error.dtype)
    count = weight.sum(dim=(0, 2, 3))
    per_source = (error * weight).sum(dim=(0, 2, 3)) / count.clamp_min(1)
    used = (count > 0).to(error.dtype)
    return (per_source * used).sum() / used.sum().clamp_min(1)


def best_k_selection(error: Tensor, valid: Tensor, k: int) -> Tensor:
    """``(B, N, H, W)`` bool: per pixel, the ``k`` valid sources with the lowest ``error``."""
    k = min(k, error.shape[1])
    ranked = torch.where(valid, error.detach(), torch.full_like(error, float("inf")))
    kth = ranked.topk(k, dim=1, largest=False).values[:, -1:]
    return valid & (ranked <= kth)


class SynthesisLoss(nn.Module):
    """``forward(output, extrinsics)`` -> dict with ``total``, each term and ``valid_fraction``.

    Args:
        weights: ``{gradient, ssim, perceptual, smoothness}`` -> alpha_1..alpha_4.
        synthesis: ``"probability"`` (paper) or ``"depth"`` (the ablation).
        min_valid_mass: probability share that must project inside a source for a pixel to count.
        best_k: keep only the best ``k`` sources per pixel (``None``: average all, as the paper).
        vgg_weights: local VGG16 state-dict file, required when ``weights.perceptual > 0``.
    """

    def __init__(
        self,
        weights: Mapping[str, float],
        synthesis: Synthesis = "probability",
        min_valid_mass: float = 0.95,
        best_k: int | None = None,
        vgg_weights: str | Path | None = None,
    ) -> None:
        super().__init__()
        if set(weights) != set(TERMS):
            raise ValueError(f"loss weights must name exactly {TERMS}, got {sorted(weights)}")
        if synthesis not in ("probability", "depth"):
            raise ValueError(f"synthesis must be 'probability' or 'depth', got {synthesis!r}")
        if best_k is not None and best_k < 1:
            raise ValueError(f"best_k must be a positive number of views or null, got {best_k}")
        self.weights = {k: float(v) for k, v in weights.items()}
        self.synthesis, self.min_valid_mass, self.best_k = synthesis, min_valid_mass, best_k
        self.vgg = VGGPerceptual(vgg_weights) if self.weights["perceptual"] > 0 else None

    def forward(self, output, extrinsics: Tensor, pixels: Sequence[Tensor] | None = None) -> dict[str, Tensor]:
        """``pixels``: per level ``(B, H_l, W_l)`` bool, the reference pixels the loss counts (None: all; the
        self-training's synthesis term counts the pixels without a label, ``systems.pseudo_supervised``)."""
        zero = output.depths[0].new_zeros(())
        terms = dict.fromkeys(TERMS, zero)
        valid_fraction = zero
        n_levels = len(output.depths)
        for level in range(n_levels):
            images, intrinsics = output.images[level], output.intrinsics[level]
            if self.synthesis == "probability":
                synthesized, valid = synthesize(
                    images,
                    intrinsics,
                    extrinsics,
                    output.hypotheses[level],
                    output.prob_volumes[level],
                    self.min_valid_mass,
                )
            else:
                synthesized, valid = synthesize(images, intrinsics, extrinsics, output.depths[level].unsqueeze(1))
            reference = images[:, 0]
            selected_pixels = None if pixels is None else pixels[level]
            if selected_pixels is not None:
                valid = valid & selected_pixels.unsqueeze(1)
            n_src = synthesized.shape[1]
            grad = torch.stack([gradient_error(synthesized[:, i], reference) for i in range(n_src)], dim=1)
            ssim = torch.stack([ssim_error(synthesized[:, i], reference) for i in range(n_src)], dim=1)
            grad_valid, ssim_valid = gradient_valid(valid), window_valid(valid)
            if self.best_k is not None:
                photometric = self.weights["gradient"] * grad + self.weights["ssim"] * ssim
                selected = best_k_selection(photometric, grad_valid, self.best_k)
                grad_valid, ssim_valid, valid = selected, ssim_valid & selected, valid & selected
            terms["gradient"] = terms["gradient"] + masked_source_mean(grad, grad_valid)
            terms["ssim"] = terms["ssim"] + masked_source_mean(ssim, ssim_valid)
            if self.vgg is not None:
                perceptual = sum(self.vgg.distance(synthesized[:, i], reference, valid[:, i]) for i in range(n_src))
                terms["perceptual"] = terms["perceptual"] + perceptual / n_src
            terms["smoothness"] = terms["smoothness"] + smoothness(output.depths[level], reference, selected_pixels)
            valid_fraction = valid_fraction + valid.float().mean() / n_levels
        total = sum(self.weights[name] * value for name, value in terms.items())
        return {"total": total, **terms, "valid_fraction": valid_fraction}
