"""Per-pixel photometric error maps and the edge-aware smoothness term (supplementary A).

Images are ``(B, 3, H, W)`` in [0, 1]; error maps are ``(B, H, W)``, meant to be averaged over
the valid pixels by the caller. Gradients are forward differences; the last row / column,
which has none, gets zero error and is left out of the validity by :func:`gradient_valid`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def image_gradients(image: Tensor) -> tuple[Tensor, Tensor]:
    """Forward differences along x and y, zero-padded to the input size (``(..., H, W)``)."""
    dx = F.pad(image[..., :, 1:] - image[..., :, :-1], (0, 1, 0, 0))
    dy = F.pad(image[..., 1:, :] - image[..., :-1, :], (0, 0, 0, 1))
    return dx, dy


def gradient_valid(valid: Tensor) -> Tensor:
    """Pixels whose forward differences in x and y only involve valid pixels ``(..., H, W)``."""
    right = F.pad(valid[..., :, 1:], (0, 1, 0, 0), value=False)
    down = F.pad(valid[..., 1:, :], (0, 0, 0, 1), value=False)
    return valid & right & down


def window_valid(valid: Tensor, size: int = 3) -> Tensor:
    """Pixels whose whole ``size x size`` window is valid ``(B, N, H, W)`` (for SSIM)."""
    shape = valid.shape
    invalid = (~valid).reshape(-1, 1, *shape[-2:]).float()
    return (F.max_pool2d(invalid, size, stride=1, padding=size // 2) == 0).reshape(shape)


def gradient_error(synthesized: Tensor, reference: Tensor) -> Tensor:
    """``|grad I_syn - grad I_ref|_1`` per pixel, summed over x/y and averaged over channels."""
    sx, sy = image_gradients(synthesized)
    rx, ry = image_gradients(reference)
    return ((sx - rx).abs() + (sy - ry).abs()).mean(dim=-3)


def ssim(x: Tensor, y: Tensor) -> Tensor:
    """Per-pixel SSIM ``(B, C, H, W)`` over 3x3 windows (reflection padded), in [-1, 1]."""
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    var_x = F.avg_pool2d(x * x, 3, 1) - mu_x**2
    var_y = F.avg_pool2d(y * y, 3, 1) - mu_y**2
    cov = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * cov + SSIM_C2)
    den = (mu_x**2 + mu_y**2 + SSIM_C1) * (var_x + var_y + SSIM_C2)
    return num / den


def ssim_error(synthesized: Tensor, reference: Tensor) -> Tensor:
    """``1 - SSIM`` per pixel, averaged over channels ``(B, H, W)``."""
    return (1 - ssim(synthesized, reference)).mean(dim=-3)


def smoothness(depth: Tensor, image: Tensor, pixels: Tensor | None = None) -> Tensor:
    """Edge-aware smoothness of the mean-normalised inverse depth (scalar per batch, mean over pixels).

    ``depth`` ``(B, H, W)`` > 0; ``image`` ``(B, 3, H, W)``. ``|d_u D~| exp(-|d_u I|) + |d_v D~| exp(-|d_v I|)``
    with ``D~ = (1/D) / mean(1/D)`` per sample, image gradients averaged over channels. ``pixels``
    ``(B, H, W)`` bool: only the differences between two such pixels count (the mean is over those).
    """
    inverse = 1.0 / depth.clamp_min(torch.finfo(depth.dtype).tiny)
    normalized = inverse / inverse.mean(dim=(-2, -1), keepdim=True)
    dx, dy = image_gradients(normalized)
    ix, iy = image_gradients(image)
    wx, wy = torch.exp(-ix.abs().mean(dim=-3)), torch.exp(-iy.abs().mean(dim=-3))
    ex, ey = (dx.abs() * wx)[..., :, :-1], (dy.abs() * wy)[..., :-1, :]
    if pixels is None:
        return ex.mean() + ey.mean()
    px = (pixels[..., :, 1:] & pixels[..., :, :-1]).to(ex.dtype)
    py = (pixels[..., 1:, :] & pixels[..., :-1, :]).to(ey.dtype)
    return (ex * px).sum() / px.sum().clamp_min(1) + (ey * py).sum() / py.sum().clamp_min(1)
