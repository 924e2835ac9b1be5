"""CVP-MVSNet (Yang et al., CVPR 2020): a cost-volume pyramid for multi-view depth.

The network (module names match the public reference checkpoints, so they load strictly):

* ``featurePyramid`` (:class:`FeatureNet`): one 9-layer 2D CNN (3x3 convolutions with bias,
  LeakyReLU(0.1), channels 3-64-64-64-32-32-32-16-16-16) applied to every level of an image
  pyramid built by repeated bilinear x0.5 downsampling.
* ``cost_reg_refine`` (:class:`CostRegularizer`): one 3D U-Net shared by all levels, turning a
  variance cost volume ``(B, 16, D, H, W)`` into logits ``(B, D, H, W)``.

Forward pass, coarsest level ``L - 1`` first:

1. ``n_planes`` fronto-parallel planes uniform in ``[depth_min, depth_max]`` (per sample); source
   features warped by plane homographies; cost = variance of the ``1 + N`` view features;
   softmax over depth; depth = expectation.
2. Every finer level: upsample the depth x2 (bicubic, as the reference), hypotheses
   ``d_up + k * delta`` for ``k = -n_residual/2 .. n_residual/2 - 1``; ``delta`` is *per pixel*,
   the depth step that moves the projection into the source views by ``pixel_interval`` pixels
   along the epipolar lines, to first order and averaged over the sources
   (:func:`~mvsself.geometry.hypotheses.pixel_depth_interval`), capped at
   ``(depth_max - depth_min) / n_residual``; cost by per-pixel projection; same U-Net.
3. Photometric confidence at the finest level: probability mass of the 4 hypotheses around the
   expected index (MVSNet).

Inputs are RGB in [0, 1] and are used as they are: the reference code only divides 8-bit
images by 255 (no mean/std normalisation), so no further normalisation is applied here.

Image sizes: the U-Net halves and doubles every level once, so each level must have even sizes,
i.e. the input must be divisible by ``2 ** n_levels``. Other sizes are padded at the bottom and
right (``pad_mode``, replicate by default; the top-left origin and therefore ``K`` are unchanged)
and every output is cropped back (:meth:`CVPMVSNetOutput.cropped`): level ``l`` has
``ceil(H / 2**l) x ceil(W / 2**l)`` pixels, level 0 exactly the input size. (The reference instead crops
DTU's 1200 rows to 1184 in its loader.)

``reference_compat=True`` reproduces the reference code's numerics, defects included:

* variance with its in-place aliasing: the reference view enters the *sum* squared,
  ``cost = (f0^2 + sum w_i^2) / V - ((f0^2 + sum w_i) / V)^2``;
* intrinsics per level as ``K[:2] / 2**l`` (no half-pixel shift) and pixel normalisation
  ``u / ((W - 1) / 2) - 1`` while sampling with ``align_corners=False``;
* one residual interval per sample: the image mean of the exact one-pixel depth step against the
  *first* source view (:func:`~mvsself.geometry.hypotheses.reference_depth_interval`), as its
  test mode computes (its training mode hard-codes 6.8085 mm instead; not reproduced);
* the plane-sweep range of sample 0 used for the whole batch.

(Then ``CVPMVSNetOutput.intrinsics`` are those reference-style ``K / 2**l`` too.)

Gradients: the expected depths and the probability volumes are differentiable; the finer levels'
hypotheses carry the gradient of the upsampled coarser depth (as in the reference's training), while
the sampling coordinates of the cost volumes and the spacing ``delta`` are computed without
gradient (as in the reference).

Speed and memory (``fast_kernels=True``, equal up to float rounding): channels-last 2D and 3D
convolutions (oneDNN is ~2x faster with them); on CPU, volumes of batch 1 that PyTorch would send to
its slow native ``Conv3d`` (N*C*D*H <= 20480, e.g. the fine level of a 160x128 training step) are run
with permuted spatial axes; batch norm folded into the convolutions in eval mode. Always: the variance
is accumulated in place one source at a time (never a stacked ``(B, V, C, D, H, W)`` volume); each
level's features are computed when that level is processed; without autograd (or with
``keep_volumes=False``) every level's volumes are dropped once it is done and the 2D CNN runs in
chunks of views. ``conv_autocast`` (e.g. ``"bfloat16"``, off by default) runs the convolutions under
``torch.autocast``; geometry, variance, softmax and regression stay in the input dtype (the geometry in full
float32 even under an enclosing autocast, :mod:`mvsself.geometry.precision`). On CUDA the layouts stay
channels-last (cuDNN's tensor-core kernels for bf16 / fp16 are channels-last ones; not measured here), the
permuted-axes fix is CPU-only, and the cost volume is built in larger pieces (:func:`cost_piece_bytes`).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mvsself.geometry.cameras import crop_intrinsics, scale_intrinsics
from mvsself.geometry.hypotheses import (
    pixel_depth_interval,
    plane_sweep_depths,
    reference_depth_interval,
    residual_hypotheses,
)
from mvsself.geometry.warping import relative_pose, warp_by_depth, warp_by_homography

__all__ = [
    "CVPMVSNet",
    "CVPMVSNetOutput",
    "ConvBnReLU3d",
    "CostRegularizer",
    "FeatureNet",
    "LevelEstimate",
    "SourceWarps",
    "cost_piece_bytes",
    "expected_depth",
    "level_intrinsics",
    "photometric_confidence",
    "variance_cost",
    "variance_cost_pieces",
]

REFERENCE_FEATURE_CHANNELS = (64, 64, 64, 32, 32, 32, 16, 16, 16)
REFERENCE_REGULARIZER_CHANNELS = (16, 32, 64)
_FEATURE_CHUNK_PIXELS = 1 << 22  # without autograd, the 2D CNN sees at most this many pixels per call


INFERENCE_BATCH_NORM = ("running", "batch")


def check_conv_autocast(name: str | None) -> None:
    """``None``, ``"auto"`` or a torch dtype name, else a ``ValueError`` naming the value."""
    if name not in (None, "auto") and not isinstance(getattr(torch, str(name), None), torch.dtype):
        raise ValueError(f"conv_autocast must be None, 'auto' or a torch dtype name, got {name!r}")


def native_bf16_autocast(device: torch.device) -> str | None:
    """What ``conv_autocast="auto"`` picks: ``"bfloat16"`` where ``device`` computes it natively, else ``None``.

    CPUs with AMX or AVX512-BF16 (emulated bf16 is slow); CUDA GPUs for which
    ``torch.cuda.is_bf16_supported()`` (Ampere and later: bf16 needs no gradient scaling, unlike float16).
    Other devices: ``None``.
    """
    if device.type == "cuda":
        return "bfloat16" if torch.cuda.is_bf16_supported() else None
    if device.type != "cpu":
        return None
    native = (
        getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)()
        or getattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)()
    )
    return "bfloat16" if native else None


@dataclass
class CVPMVSNetOutput:
    """What :meth:`CVPMVSNet.forward` returns. Every list is ordered by level, level 0 (input resolution) first.

    Attributes:
        depths: ``L`` tensors ``(B, H_l, W_l)``, the expected depth of each level (scene units).
        confidence: ``(B, H, W)`` photometric confidence of the finest level, in [0, 1] (no gradient).
        prob_volumes: ``L`` tensors ``(B, D_l, H_l, W_l)``, softmax over the hypotheses (empty when
            volumes were not kept).
        hypotheses: ``L`` tensors ``(B, D_l, H_l, W_l)``, the depth of every hypothesis; for the
            coarsest level an expanded view of the ``(B, D, 1, 1)`` planes (empty when not kept).
            Gradients flow through the finer levels' hypotheses into the coarser depth.
        intrinsics: ``L`` tensors ``(B, V, 3, 3)``, the intrinsics used for level ``l`` (for images of
            ``H_l x W_l`` pixels).
        images: ``L`` tensors ``(B, V, 3, H_l, W_l)``, the image pyramid the network saw (views).
    """

    depths: list[Tensor]
    confidence: Tensor
    prob_volumes: list[Tensor] = field(default_factory=list)
    hypotheses: list[Tensor] = field(default_factory=list)
    intrinsics: list[Tensor] = field(default_factory=list)
    images: list[Tensor] = field(default_factory=list)

    @property
    def depth(self) -> Tensor:
        """The finest depth map ``(B, H, W)``."""
        return self.depths[0]

    def cropped(self, height: int, width: int) -> CVPMVSNetOutput:
        """The output for the top-left ``height x width`` pixels of the input: level ``l`` cropped to its top-left
        ``ceil(height / 2**l) x ceil(width / 2**l)`` pixels (views, no copies); the intrinsics are unchanged, as the
        origin is."""
        sizes = [(math.ceil(height / 2**level), math.ceil(width / 2**level)) for level in range(len(self.depths))]
        return CVPMVSNetOutput(
            depths=_top_left(self.depths, sizes),
            confidence=self.confidence[..., :height, :width],
            prob_volumes=_top_left(self.prob_volumes, sizes),
            hypotheses=_top_left(self.hypotheses, sizes),
            intrinsics=self.intrinsics,
            images=_top_left(self.images, sizes),
        )


def _top_left(per_level: list[Tensor], sizes: list[tuple[int, int]]) -> list[Tensor]:
    """``per_level[l][..., :h_l, :w_l]`` for ``(h_l, w_l) = sizes[l]``; an empty list (volumes not kept) stays empty."""
    if not per_level:
        return []
    return [t[..., :h, :w] for t, (h, w) in zip(per_level, sizes, strict=True)]


class LevelEstimate(NamedTuple):
    """What one pyramid level of :meth:`CVPMVSNet.forward` gives, at the padded size.

    Attributes:
        depth: ``(B, h, w)`` the expected depth.
        prob: ``(B, D, h, w)`` softmax over the hypotheses; ``None`` where the volumes are not kept.
        hypotheses: ``(B, D, h, w)`` the depth of every hypothesis (the coarsest level's an expanded view of its
            ``(B, D, 1, 1)`` planes); ``None`` where the volumes are not kept.
    """

    depth: Tensor
    prob: Tensor | None
    hypotheses: Tensor | None


class FeatureNet(nn.Module):
    """The 2D CNN shared by every pyramid level: ``(N, 3, H, W)`` -> ``(N, C_out, H, W)``.

    Layer ``i`` is ``nn.Sequential(Conv2d(3x3, stride 1, pad 1, bias), LeakyReLU)``, named
    ``conv0aa, conv0ba, conv0bb, ...`` as in the reference.
    """

    def __init__(
        self,
        channels: Sequence[int] = REFERENCE_FEATURE_CHANNELS,
        in_channels: int = 3,
        negative_slope: float = 0.1,
    ) -> None:
        super().__init__()
        channels = [int(c) for c in channels]
        if not channels:
            raise ValueError("FeatureNet needs at least one layer")
        names = ["conv0aa"] + [f"conv0b{chr(ord('a') + i)}" for i in range(len(channels) - 1)]
        for name, c_in, c_out in zip(names, [in_channels, *channels[:-1]], channels, strict=True):
            layer = nn.Sequential(
                nn.Conv2d(c_in, c_out, kernel_size=3, stride=1, padding=1, bias=True),
                nn.LeakyReLU(negative_slope, inplace=True),
            )
            self.add_module(name, layer)
        self.out_channels = channels[-1]

    def forward(self, images: Tensor) -> Tensor:
        x = images
        for layer in self.children():
            x = layer(x)
        return x


# PyTorch (2.x, CPU, float32) runs a convolution whose input has batch 1 and N*C*D*H <= 20480 with a
# slow native kernel instead of oneDNN (a heuristic in ATen's Convolution.cpp). 3D convolutions are
# symmetric in their spatial axes, so such volumes are run as (N, C, H, W, D) instead, with the kernels
# permuted alike: same result, oneDNN speed.
_NATIVE_CONV_LIMIT = 20480


def fold_batchnorm(weight: Tensor, bias: Tensor | None, bn: nn.BatchNorm3d, out_dim: int = 0) -> tuple[Tensor, Tensor]:
    """Weight and bias of a convolution followed by ``bn`` in eval mode, as one convolution.

    ``out_dim`` is the output-channel axis of ``weight`` (0 for ``Conv3d``, 1 for ``ConvTranspose3d``).
    """
    scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
    shape = [1] * weight.dim()
    shape[out_dim] = -1
    shift = bn.bias - bn.running_mean * scale
    if bias is not None:
        shift = shift + bias * scale
    return weight * scale.view(shape), shift


def _permute_spatial(t: tuple[int, ...]) -> tuple[int, ...]:
    return (t[1], t[2], t[0])


def _conv3d(
    conv: nn.Conv3d | nn.ConvTranspose3d, x: Tensor, weight: Tensor, bias: Tensor | None, permuted: bool
) -> Tensor:
    stride, padding, dilation = conv.stride, conv.padding, conv.dilation
    if permuted:  # x is (N, C, H, W, D): permute the kernel and the per-axis settings alike
        weight = weight.permute(0, 1, 3, 4, 2)
        stride, padding, dilation = _permute_spatial(stride), _permute_spatial(padding), _permute_spatial(dilation)
    if isinstance(conv, nn.ConvTranspose3d):
        output_padding = _permute_spatial(conv.output_padding) if permuted else conv.output_padding
        return F.conv_transpose3d(x, weight, bias, stride, padding, output_padding, conv.groups, dilation)
    return F.conv3d(x, weight, bias, stride, padding, dilation, conv.groups)


class BatchNorm3d(nn.BatchNorm3d):
    """``nn.BatchNorm3d`` that can normalise by the batch's own statistics in eval mode too.

    ``batch_stats_in_eval=True`` (see :attr:`CVPMVSNet.inference_batch_norm`): outside training the
    input is normalised by its own per-channel mean and variance, exactly as a training step at that
    batch size normalises it, and the running statistics are neither used nor updated.
    """

    batch_stats_in_eval: bool = False

    def forward(self, x: Tensor) -> Tensor:
        if self.training or not self.batch_stats_in_eval:
            return super().forward(x)
        return F.batch_norm(x, None, None, self.weight, self.bias, True, 0.0, self.eps)

    def uses_running_stats(self) -> bool:
        return not self.training and not self.batch_stats_in_eval and self.running_mean is not None


def _conv_bn_relu(
    conv: nn.Conv3d | nn.ConvTranspose3d, bn: BatchNorm3d, x: Tensor, permuted: bool, fold: bool
) -> Tensor:
    if not fold or not bn.uses_running_stats():
        y = bn(_conv3d(conv, x, conv.weight, conv.bias, permuted))
    else:  # eval: fold the normalisation into the convolution (one pass less over the volume)
        w, b = fold_batchnorm(conv.weight, conv.bias, bn, out_dim=1 if isinstance(conv, nn.ConvTranspose3d) else 0)
        y = _conv3d(conv, x, w, b, permuted)
    return F.relu(y, inplace=True)


class ConvBnReLU3d(nn.Module):
    """``Conv3d`` (no bias) + ``BatchNorm3d`` + ReLU, with the reference's ``conv`` / ``bn`` names."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv3d(in_channels, out_channels, kernel_size=3, stride=stride, padding=1, bias=False)
        self.bn = BatchNorm3d(out_channels)

    def forward(self, x: Tensor, permuted: bool = False, fold: bool = False) -> Tensor:
        return _conv_bn_relu(self.conv, self.bn, x, permuted, fold)


class CostRegularizer(nn.Module):
    """The 3D U-Net: cost ``(B, C_in, D, H, W)`` -> logits ``(B, D, H, W)``; ``D, H, W`` must be even.

    ``channels = (c0, c1, c2)``: two ``c0`` stages at full resolution, a stride-2 stage to ``c1``
    with two more ``c1`` stages, three ``c2`` stages, a stride-1 transposed convolution back to
    ``c1`` added to the ``c1`` stage, a stride-2 transposed convolution back to ``c0`` added to the
    first stage, and a final 3D convolution (with bias) to one channel.

    ``fast_kernels`` (speed only): run channels-last, on CPU permute the spatial axes of volumes
    that PyTorch would send to its slow native kernel (see ``_NATIVE_CONV_LIMIT``), and in eval mode
    fold the batch norms into the convolutions.
    """

    def __init__(
        self,
        in_channels: int = 16,
        channels: Sequence[int] = REFERENCE_REGULARIZER_CHANNELS,
        fast_kernels: bool = True,
    ) -> None:
        super().__init__()
        c0, c1, c2 = (int(c) for c in channels)
        self.conv0 = ConvBnReLU3d(in_channels, c0)
        self.conv0a = ConvBnReLU3d(c0, c0)
        self.conv1 = ConvBnReLU3d(c0, c1, stride=2)
        self.conv2 = ConvBnReLU3d(c1, c1)
        self.conv2a = ConvBnReLU3d(c1, c1)
        self.conv3 = ConvBnReLU3d(c1, c2)
        self.conv4 = ConvBnReLU3d(c2, c2)
        self.conv4a = ConvBnReLU3d(c2, c2)
        self.conv5 = nn.Sequential(
            nn.ConvTranspose3d(c2, c1, kernel_size=3, padding=1, output_padding=0, stride=1, bias=False),
            BatchNorm3d(c1),
            nn.ReLU(inplace=True),
        )
        self.conv6 = nn.Sequential(
            nn.ConvTranspose3d(c1, c0, kernel_size=3, padding=1, output_padding=1, stride=2, bias=False),
            BatchNorm3d(c0),
            nn.ReLU(inplace=True),
        )
        self.prob0 = nn.Conv3d(c0, 1, kernel_size=3, stride=1, padding=1)
        self.fast_kernels = bool(fast_kernels)
        self._widths = (min(in_channels, c0), min(c1, c2))

    def _use_permuted(self, cost: Tensor) -> bool:
        if not self.fast_kernels or cost.device.type != "cpu" or cost.dtype != torch.float32:
            return False
        if torch.is_autocast_enabled("cpu"):  # reduced-precision convolutions always go to oneDNN
            return False
        B, _, D, H, W = cost.shape
        if B > 1:  # batches > 1 always get oneDNN
            return False
        full, half = self._widths
        smallest = min(full * D * H, half * (D // 2) * (H // 2))
        return smallest <= _NATIVE_CONV_LIMIT < min(full * H * W, half * (H // 2) * (W // 2))

    def forward(self, cost: Tensor) -> Tensor:
        if any(s % 2 for s in cost.shape[-3:]):
            raise ValueError(f"the cost volume's depth, height and width must be even, got {tuple(cost.shape[-3:])}")
        permuted = self._use_permuted(cost)
        if permuted:
            cost = cost.permute(0, 1, 3, 4, 2)
        if self.fast_kernels:
            cost = cost.contiguous(memory_format=torch.channels_last_3d)
        grad = torch.is_grad_enabled()
        p, f = permuted, self.fast_kernels
        c0 = self.conv0a(self.conv0(cost, p, f), p, f)
        del cost
        c2 = self.conv2a(self.conv2(self.conv1(c0, p, f), p, f), p, f)
        c4 = self.conv4a(self.conv4(self.conv3(c2, p, f), p, f), p, f)
        # Without autograd the skip connections are added in place (saves a full-size volume).
        c5 = _conv_bn_relu(self.conv5[0], self.conv5[1], c4, p, f)
        del c4
        c5 = c2 + c5 if grad else c5.add_(c2)
        del c2
        c6 = _conv_bn_relu(self.conv6[0], self.conv6[1], c5, p, f)
        del c5
        c6 = c0 + c6 if grad else c6.add_(c0)
        del c0
        logits = _conv3d(self.prob0, c6, self.prob0.weight, self.prob0.bias, permuted).squeeze(1)
        return logits.permute(0, 3, 1, 2).contiguous() if permuted else logits


class SourceWarps:
    """The source views' features of one level warped onto the reference's depth hypotheses, whole or by pieces.

    ``hypotheses`` ``(B, D)`` are fronto-parallel planes (homography warps,
    :func:`~mvsself.geometry.warping.warp_by_homography`), ``(B, D, h, w)`` per-pixel depths (projection,
    :func:`~mvsself.geometry.warping.warp_by_depth`). ``feats``: the ``V`` views' features ``(B, C, h, w)``, view 0
    the reference; ``K`` ``(B, V, 3, 3)`` and ``K_ref_inv`` the inverse of ``K[:, 0]``; ``src_T_ref``
    ``(B, V - 1, 4, 4)``. The reference camera of the rows a piece starts at, and its inverse, are computed once for
    all sources and hypotheses.
    """

    def __init__(
        self,
        feats: Sequence[Tensor],
        K: Tensor,
        K_ref_inv: Tensor,
        src_T_ref: Tensor,
        hypotheses: Tensor,
        *,
        reference_compat: bool = False,
    ) -> None:
        self.feats, self.K, self.src_T_ref, self.hypotheses = feats, K, src_T_ref, hypotheses
        self.planes = hypotheses.dim() == 2
        self.reference_compat = reference_compat
        self.height, self.width = feats[0].shape[-2:]
        self._reference_cameras = {0: (K[:, 0], K_ref_inv)}  # first row -> (K, inverse) of the rows from there

    def reference_camera(self, first_row: int) -> tuple[Tensor, Tensor]:
        """The intrinsics ``(B, 3, 3)`` of the reference's rows from ``first_row`` on, and their inverse."""
        if first_row not in self._reference_cameras:
            K_rows = crop_intrinsics(self.K[:, 0], 0, first_row)
            self._reference_cameras[first_row] = (K_rows, torch.linalg.inv(K_rows))
        return self._reference_cameras[first_row]

    def __call__(self, i: int, d0: int = 0, d1: int | None = None, r0: int = 0, r1: int | None = None) -> Tensor:
        """Source ``i``'s (1-based) features for hypotheses ``d0:d1`` and reference rows ``r0:r1``:
        ``(B, C, d1 - d0, r1 - r0, w)`` (the :func:`variance_cost_pieces` ``warp_piece`` protocol)."""
        K_ref, K_ref_inv = self.reference_camera(r0)
        camera = (self.feats[i], K_ref, self.K[:, i], self.src_T_ref[:, i - 1])
        if self.planes:
            rows = (self.height if r1 is None else r1) - r0
            depths = self.hypotheses[:, d0:d1]
            return warp_by_homography(*camera, depths, rows, self.width, self.reference_compat, K_ref_inv)
        depths = self.hypotheses[:, d0:d1, r0:r1]
        return warp_by_depth(*camera, depths, self.reference_compat, K_ref_inv)


def variance_cost(
    ref: Tensor,
    warped: Iterable[Tensor] | None = None,
    *,
    reference_compat: bool = False,
    memory_format: torch.memory_format = torch.contiguous_format,
) -> Tensor:
    """Variance of ``1 + N`` feature volumes over the views (the CVP-MVSNet / MVSNet cost).

    Args:
        ref: ``(B, C, 1, H, W)`` or ``(B, C, D, H, W)`` reference features (broadcast over depth).
        warped: the ``N >= 1`` warped source volumes ``(B, C, D, H, W)``; any iterable, consumed
            one at a time (pass a generator to keep only one warped volume alive).
        reference_compat: reproduce the reference's aliasing defect, where the reference features
            enter the sum squared: ``(f0^2 + sum w^2) / V - ((f0^2 + sum w) / V)^2``.
        memory_format: layout of the result (the last step writes it directly, without autograd).

    Returns:
        ``(B, C, D, H, W)`` ``mean(f^2) - mean(f)^2``. Accumulated in place (autograd-safe).
    """
    ref_sq = ref * ref
    total = squares = None
    n_views = 1
    for w in warped or ():
        n_views += 1
        if total is None:
            total = w + (ref_sq if reference_compat else ref)
            squares = torch.addcmul(ref_sq, w, w)
        else:
            total.add_(w)
            squares.addcmul_(w, w)
        del w
    if total is None:
        raise ValueError("variance_cost needs at least one source volume")
    total.div_(n_views)
    squares.div_(n_views)
    if torch.is_grad_enabled() or squares.is_contiguous(memory_format=memory_format):
        return squares.addcmul_(total, total, value=-1.0).contiguous(memory_format=memory_format)
    out = torch.empty_like(squares, memory_format=memory_format)
    return torch.addcmul(squares, total, total, value=-1.0, out=out)


# The pieces of a cost volume built without autograd (variance_cost_pieces): on CPU 16 MiB, so that glibc
# recycles their memory instead of mapping fresh zeroed pages for every large temporary (which costs as much
# as the warping itself); on a GPU 256 MiB, a few large kernels a source (a 1600x1200 level's 8 hypotheses
# of 16 channels, 0.98 GB a source, in 4 pieces instead of 64) for at most 256 MiB of scratch memory.
COST_PIECE_BYTES = {"cpu": 16 << 20}
COST_PIECE_BYTES_ELSEWHERE = 256 << 20


def cost_piece_bytes(device: torch.device) -> int:
    """The largest piece :func:`variance_cost_pieces` builds at once on ``device`` (bytes)."""
    return COST_PIECE_BYTES.get(torch.device(device).type, COST_PIECE_BYTES_ELSEWHERE)


def variance_cost_pieces(
    ref: Tensor,
    n_sources: int,
    depth_size: int,
    warp_piece: Callable[[int, int, int, int, int], Tensor],
    *,
    reference_compat: bool = False,
    memory_format: torch.memory_format = torch.contiguous_format,
    piece_bytes: int | None = None,
) -> Tensor:
    """:func:`variance_cost` without autograd, from warps of pieces of the volume.

    ``warp_piece(i, d0, d1, r0, r1)`` returns source ``i``'s (1-based) warped features for
    hypotheses ``d0:d1`` and reference rows ``r0:r1``, ``(B, C, d1 - d0, r1 - r0, W)``. Pieces are
    at most ``piece_bytes`` (default: :func:`cost_piece_bytes` of ``ref``'s device). ``ref`` is
    ``(B, C, 1, H, W)``.
    """
    B, C, _, H, W = ref.shape
    shape = (B, C, depth_size, H, W)
    ref_sq = ref * ref
    total = (ref_sq if reference_compat else ref).expand(shape).contiguous()
    squares = ref_sq.expand(shape).contiguous()
    piece_bytes = cost_piece_bytes(ref.device) if piece_bytes is None else piece_bytes
    row_bytes = B * C * W * ref.element_size()
    if row_bytes * H <= piece_bytes:  # whole planes, several at a time
        k = piece_bytes // (row_bytes * H)
        pieces = [(d, min(d + k, depth_size), 0, H) for d in range(0, depth_size, k)]
    else:  # one plane, several rows at a time
        rows = max(1, piece_bytes // row_bytes)
        pieces = [(d, d + 1, r, min(r + rows, H)) for d in range(depth_size) for r in range(0, H, rows)]
    for i in range(1, n_sources + 1):
        for d0, d1, r0, r1 in pieces:
            w = warp_piece(i, d0, d1, r0, r1)
            total[:, :, d0:d1, r0:r1].add_(w)
            squares[:, :, d0:d1, r0:r1].addcmul_(w, w)
            del w
    n_views = n_sources + 1
    total.div_(n_views)
    squares.div_(n_views)
    out = torch.empty_like(squares, memory_format=memory_format)
    return torch.addcmul(squares, total, total, value=-1.0, out=out)


def expected_depth(prob: Tensor, hypotheses: Tensor) -> Tensor:
    """Depth regression ``sum_d P(d) d``: ``prob`` ``(B, D, H, W)``, ``hypotheses`` broadcastable -> ``(B, H, W)``."""
    return (prob * hypotheses).sum(1)


def photometric_confidence(prob: Tensor) -> Tensor:
    """MVSNet's photometric confidence ``(B, H, W)`` of a probability volume ``(B, D, H, W)``.

    With ``k = floor(sum_d P(d) d)`` the expected hypothesis index, the confidence is
    ``P(k - 1) + P(k) + P(k + 1) + P(k + 2)`` (zero outside ``[0, D)``). No gradient.
    """
    with torch.no_grad():
        n = prob.shape[1]
        idx = torch.arange(n, device=prob.device, dtype=prob.dtype).view(1, n, 1, 1)
        k = (prob * idx).sum(1, keepdim=True).long().clamp_(0, n - 1)  # floor for non-negative values
        padded = F.pad(prob, (0, 0, 0, 0, 1, 2))  # padded[:, j] = prob[:, j - 1]
        conf = sum(padded.gather(1, k + j) for j in range(4))
        return conf.squeeze(1)


def level_intrinsics(K: Tensor, level: int, *, reference_compat: bool = False) -> Tensor:
    """Intrinsics ``(..., 3, 3)`` for pyramid level ``level`` (images ``2**level`` times smaller).

    Default: the pixel-centre-correct :func:`~mvsself.geometry.cameras.scale_intrinsics`.
    ``reference_compat``: the reference's ``K[:2] / 2**level``.
    """
    if level == 0:
        return K
    s = 0.5**level
    if reference_compat:
        K = K.clone()
        K[..., :2, :] = K[..., :2, :] * s
        return K
    return scale_intrinsics(K, s, s)


def _check_features(features: Sequence[Sequence[Tensor]], pyramid: list[Tensor]) -> None:
    if len(features) != len(pyramid):
        raise ValueError(f"features for {len(features)} levels, the network runs {len(pyramid)}")
    for level, (feats, images) in enumerate(zip(features, pyramid, strict=True)):
        B, V, _, h, w = images.shape
        if len(feats) != V or any(f.shape[0] != B or f.shape[-2:] != (h, w) for f in feats):
            shapes = [tuple(f.shape) for f in feats]
            raise ValueError(f"level {level}: features {shapes} do not fit {V} views of {B}x{h}x{w}")


class CVPMVSNet(nn.Module):
    """CVP-MVSNet; the defaults build the reference architecture (551,585 trainable parameters).

    Args:
        n_levels: pyramid levels used when ``forward`` gets no ``n_levels`` (the training setting;
            inference may use more or fewer with the same weights).
        n_planes: fronto-parallel planes at the coarsest level (even).
        n_residual: per-pixel hypotheses at every finer level (even).
        pixel_interval: spacing of the residual hypotheses, in source-image pixels.
        centred_residuals: residual offsets ``k + 1/2`` (symmetric about the upsampled depth) instead of the
            reference's ``k = -n/2 .. n/2 - 1``, over which a flat distribution expects half a step nearer
            the camera. Ignored with ``reference_compat``.
        upsample_mode: how the depth is upsampled between levels (``interpolate`` mode).
        feature_channels: output channels of the 2D CNN's layers.
        regularizer_channels: the U-Net's three widths.
        reference_compat: reproduce the reference code's numerics (see the module docstring).
        pad_mode: ``F.pad`` mode for sizes not divisible by ``2 ** n_levels``.
        fast_kernels: speed-only execution choices: channels-last convolutions; on CPU, permuted
            spatial axes where PyTorch would use its slow native 3D convolution; batch norm folded
            into the convolutions in eval mode. Equal up to float rounding; ``False`` runs plain
            NCHW modules like the reference.
        conv_autocast: ``None`` or a dtype name (``"bfloat16"``, ``"float16"``) for autocast of the
            convolutions (speed; changes the numerics slightly); ``"auto"``: bfloat16 on CPUs with
            native bfloat16 units (AMX or AVX512-BF16, about 3x faster inference) and on CUDA GPUs
            that support it (:func:`native_bf16_autocast`), else off. ``"float16"`` is for inference:
            training with it needs a gradient scaler, which only ``trainer.precision=16-mixed`` has
            (the tasks refuse it otherwise).
        inference_batch_norm: how the U-Net's batch norms normalise outside training: ``"running"``
            (PyTorch's eval mode: the running statistics of training, averaged over every level's
            volumes) or ``"batch"`` (each batch's own statistics, as a training step normalises it,
            and as the reference's evaluation runs: it never calls ``eval()``).
    """

    def __init__(
        self,
        n_levels: int = 2,
        n_planes: int = 48,
        n_residual: int = 8,
        pixel_interval: float = 1.0,
        centred_residuals: bool = False,
        upsample_mode: str = "bicubic",
        feature_channels: Sequence[int] = REFERENCE_FEATURE_CHANNELS,
        regularizer_channels: Sequence[int] = REFERENCE_REGULARIZER_CHANNELS,
        reference_compat: bool = False,
        pad_mode: str = "replicate",
        fast_kernels: bool = True,
        conv_autocast: str | None = None,
        inference_batch_norm: str = "batch",
    ) -> None:
        super().__init__()
        if n_levels < 1:
            raise ValueError(f"n_levels must be >= 1, got {n_levels}")
        for name, value in (("n_planes", n_planes), ("n_residual", n_residual)):
            if value < 2 or value % 2:
                raise ValueError(f"{name} must be even and >= 2 (the U-Net halves the depth axis), got {value}")
        check_conv_autocast(conv_autocast)
        # Registration order = the reference state-dict order.
        self.featurePyramid = FeatureNet(feature_channels)
        self.cost_reg_refine = CostRegularizer(self.featurePyramid.out_channels, regularizer_channels, fast_kernels)
        self.n_levels = int(n_levels)
        self.n_planes = int(n_planes)
        self.n_residual = int(n_residual)
        self.pixel_interval = float(pixel_interval)
        self.centred_residuals = bool(centred_residuals) and not reference_compat
        self.upsample_mode = str(upsample_mode)
        self.reference_compat = bool(reference_compat)
        self.pad_mode = str(pad_mode)
        self.conv_autocast = conv_autocast
        self.inference_batch_norm = inference_batch_norm

    @property
    def inference_batch_norm(self) -> str:
        """``"running"`` or ``"batch"``: the statistics the batch norms use outside training."""
        return self._inference_batch_norm

    @inference_batch_norm.setter
    def inference_batch_norm(self, value: str) -> None:
        if value not in INFERENCE_BATCH_NORM:
            raise ValueError(f"inference_batch_norm must be one of {INFERENCE_BATCH_NORM}, got {value!r}")
        self._inference_batch_norm = value
        for module in self.modules():
            if isinstance(module, BatchNorm3d):
                module.batch_stats_in_eval = value == "batch"

    @property
    def fast_kernels(self) -> bool:
        """Speed-only execution choices on/off (shared with the U-Net)."""
        return self.cost_reg_refine.fast_kernels

    @fast_kernels.setter
    def fast_kernels(self, value: bool) -> None:
        self.cost_reg_refine.fast_kernels = bool(value)

    # ------------------------------------------------------------------ helpers
    def _autocast(self, device: torch.device):
        name = native_bf16_autocast(device) if self.conv_autocast == "auto" else self.conv_autocast
        if name is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=device.type, dtype=getattr(torch, name))

    def _features(self, images: Tensor) -> list[Tensor]:
        """Features of one level: images ``(B, V, 3, h, w)`` -> ``V`` tensors ``(B, C, h, w)``.

        View-major batches, so that each view's features are one contiguous block. With autograd
        all views go in one call; without, in chunks of at most ``_FEATURE_CHUNK_PIXELS`` pixels
        (bounds the memory of the 64-channel activations at high resolution).
        """
        B, V = images.shape[:2]
        dtype = images.dtype
        fmt = torch.channels_last if self.fast_kernels else torch.contiguous_format
        x = images.transpose(0, 1).reshape(V * B, *images.shape[2:])
        per_chunk = V if torch.is_grad_enabled() else max(1, _FEATURE_CHUNK_PIXELS // (B * x[0, 0].numel()))
        feats: list[Tensor] = []
        with self._autocast(images.device):
            for v0 in range(0, V, per_chunk):
                chunk = x[v0 * B : (v0 + per_chunk) * B].contiguous(memory_format=fmt)
                feats.extend(self.featurePyramid(chunk).to(dtype).split(B, dim=0))
        return feats

    def _cost_volume(
        self,
        images: Tensor,
        features: Sequence[Tensor] | None,
        K: Tensor,
        K_ref_inv: Tensor,
        src_T_ref: Tensor,
        hypo: Tensor,
    ) -> Tensor:
        """Variance cost ``(B, C, D, h, w)`` of one level.

        ``images`` ``(B, V, 3, h, w)``, or their ``features`` (``V`` tensors ``(B, C, h, w)``), which are then not
        computed; ``K`` ``(B, V, 3, 3)`` for this level and ``K_ref_inv`` the inverse of its reference view's;
        ``hypo``: plane depths ``(B, D)`` or per-pixel depths ``(B, D, h, w)``, without gradient (see
        :class:`SourceWarps`). Without autograd the volume is built from pieces (see :func:`variance_cost_pieces`).
        """
        feats = self._features(images) if features is None else features
        compat = self.reference_compat
        fmt = torch.channels_last_3d if self.fast_kernels else torch.contiguous_format
        # The warped volumes come out of grid_sample as contiguous NCDHW: match that layout.
        ref = feats[0].contiguous().unsqueeze(2)
        warps = SourceWarps(feats, K, K_ref_inv, src_T_ref, hypo, reference_compat=compat)
        if torch.is_grad_enabled():
            whole = (warps(i) for i in range(1, len(feats)))
            return variance_cost(ref, whole, reference_compat=compat, memory_format=fmt)
        return variance_cost_pieces(
            ref, len(feats) - 1, hypo.shape[1], warps, reference_compat=compat, memory_format=fmt
        )

    def _regularize(self, cost: Tensor) -> Tensor:
        with self._autocast(cost.device):
            logits = self.cost_reg_refine(cost)
        return logits.to(cost.dtype)

    def _upsample(self, depth: Tensor) -> Tensor:
        align = {"align_corners": False} if self.upsample_mode in ("linear", "bilinear", "bicubic") else {}
        return F.interpolate(depth.unsqueeze(1), scale_factor=2, mode=self.upsample_mode, **align).squeeze(1)

    # ------------------------------------------------------------------ forward
    def forward(
        self,
        images: Tensor,
        intrinsics: Tensor,
        extrinsics: Tensor,
        depth_min: Tensor,
        depth_max: Tensor,
        n_levels: int | None = None,
        keep_volumes: bool | None = None,
        features: Sequence[Sequence[Tensor]] | None = None,
    ) -> CVPMVSNetOutput:
        """Depth of view 0 of every sample.

        Args:
            images: ``(B, V, 3, H, W)`` RGB in [0, 1]; view 0 is the reference, ``V >= 2``.
            intrinsics: ``(B, V, 3, 3)`` for images of ``H x W`` pixels.
            extrinsics: ``(B, V, 4, 4)`` world->camera.
            depth_min, depth_max: ``(B,)`` reference depth range (scene units).
            n_levels: pyramid levels (default: the constructor's).
            keep_volumes: keep the per-level probability volumes and hypotheses in the output;
                default: only when autograd is enabled.
            features: the views' 2D features as :meth:`view_features` gives them for ``images``
                (per level, per view), instead of computing them here.

        Returns:
            :class:`CVPMVSNetOutput`; tensors in ``images``' dtype and device.
        """
        if images.dim() != 5 or images.shape[2] != 3:
            raise ValueError(f"images must be (B, V, 3, H, W), got {tuple(images.shape)}")
        B, V, _, H, W = images.shape
        if V < 2:
            raise ValueError("CVP-MVSNet needs a reference view and at least one source view")
        L = self._levels(n_levels)
        keep = torch.is_grad_enabled() if keep_volumes is None else bool(keep_volumes)
        dtype, device = images.dtype, images.device
        intrinsics = intrinsics.to(dtype)
        extrinsics = extrinsics.to(dtype)
        depth_min = torch.as_tensor(depth_min, dtype=dtype, device=device).reshape(-1).expand(B)
        depth_max = torch.as_tensor(depth_max, dtype=dtype, device=device).reshape(-1).expand(B)

        pyramid = self._image_pyramid(images, L)
        if features is not None:
            _check_features(features, pyramid)
        Ks = [level_intrinsics(intrinsics, level, reference_compat=self.reference_compat) for level in range(L)]
        src_T_ref = relative_pose(extrinsics[:, :1], extrinsics[:, 1:])  # (B, N, 4, 4)

        estimates: list[LevelEstimate] = []  # coarsest first
        for level in range(L - 1, -1, -1):
            estimates.append(
                self._level(
                    pyramid[level],
                    None if features is None else features[level],
                    Ks[level],
                    src_T_ref,
                    estimates[-1].depth if estimates else None,
                    depth_min,
                    depth_max,
                    keep_volumes=keep or level == 0,  # the finest probabilities give the confidence
                )
            )
        finest_first = estimates[::-1]
        padded = CVPMVSNetOutput(
            depths=[e.depth for e in finest_first],
            confidence=photometric_confidence(finest_first[0].prob),
            prob_volumes=[e.prob for e in finest_first] if keep else [],
            hypotheses=[e.hypotheses for e in finest_first] if keep else [],
            intrinsics=Ks,
            images=pyramid,
        )
        return padded.cropped(H, W)

    def _level(
        self,
        images: Tensor,
        features: Sequence[Tensor] | None,
        K: Tensor,
        src_T_ref: Tensor,
        coarser_depth: Tensor | None,
        depth_min: Tensor,
        depth_max: Tensor,
        keep_volumes: bool,
    ) -> LevelEstimate:
        """One pyramid level of :meth:`forward`: ``images`` ``(B, V, 3, h, w)`` (or their ``features``, per view),
        ``K`` ``(B, V, 3, 3)`` for ``h x w`` pixels. The coarsest level (``coarser_depth=None``) sweeps planes, every
        finer one refines the coarser level's depth ``(B, h / 2, w / 2)``."""
        K_ref_inv = torch.linalg.inv(K[:, 0])  # once a level: every warp and the hypotheses' spacing use it
        if coarser_depth is None:
            sampled = self._plane_depths(depth_min, depth_max)  # (B, D), no gradient
            hypo = sampled[:, :, None, None]
        else:
            hypo = self._residual_depths(coarser_depth, K, K_ref_inv, src_T_ref, depth_min, depth_max)
            sampled = hypo.detach()  # the sampling coordinates carry no gradient
        # Nested calls, so that the features, the cost volume and the logits are freed as soon as they are used.
        prob = torch.softmax(
            self._regularize(self._cost_volume(images, features, K, K_ref_inv, src_T_ref, sampled)), dim=1
        )
        depth = expected_depth(prob, hypo)
        if not keep_volumes:
            return LevelEstimate(depth, None, None)
        return LevelEstimate(depth, prob, hypo.expand(-1, -1, *prob.shape[-2:]))

    def view_features(self, images: Tensor, n_levels: int | None = None) -> list[list[Tensor]]:
        """The 2D features of ``images`` ``(B, V, 3, H, W)`` that :meth:`forward` computes: per level
        (level 0 first) ``V`` tensors ``(B, C, h_l, w_l)``. A view's features depend on its image alone,
        so inference over the samples of a scan can compute them once per view (``forward(features=)``)."""
        return [self._features(level) for level in self._image_pyramid(images, self._levels(n_levels))]

    def _levels(self, n_levels: int | None) -> int:
        L = self.n_levels if n_levels is None else int(n_levels)
        if L < 1:
            raise ValueError(f"n_levels must be >= 1, got {L}")
        return L

    def _image_pyramid(self, images: Tensor, n_levels: int) -> list[Tensor]:
        """``(B, V, 3, H_l, W_l)`` per level, level 0 first: the images padded at the bottom / right to a
        multiple of ``2**n_levels`` (K is unchanged), then halved (bilinear) level by level."""
        B, V, _, H, W = images.shape
        m = 2**n_levels
        Hp, Wp = math.ceil(H / m) * m, math.ceil(W / m) * m
        x = images.reshape(B * V, 3, H, W)
        if (Hp, Wp) != (H, W):
            x = F.pad(x, (0, Wp - W, 0, Hp - H), mode=self.pad_mode)
        pyramid = [x.view(B, V, 3, Hp, Wp)]
        for _ in range(1, n_levels):
            x = F.interpolate(x, scale_factor=0.5, mode="bilinear", align_corners=False)
            pyramid.append(x.view(B, V, 3, *x.shape[-2:]))
        return pyramid

    def _plane_depths(self, depth_min: Tensor, depth_max: Tensor) -> Tensor:
        """The coarsest level's hypotheses ``(B, D)``: ``n_planes`` fronto-parallel planes across each sample's depth
        range, without gradient."""
        if self.reference_compat:  # the reference sweeps every sample of a batch over the first one's range
            B = depth_min.shape[0]
            depth_min, depth_max = depth_min[:1].expand(B), depth_max[:1].expand(B)
        return plane_sweep_depths(depth_min, depth_max, self.n_planes).detach()

    def _residual_depths(
        self,
        coarser_depth: Tensor,
        K: Tensor,
        K_ref_inv: Tensor,
        src_T_ref: Tensor,
        depth_min: Tensor,
        depth_max: Tensor,
    ) -> Tensor:
        """A finer level's hypotheses ``(B, n_residual, h, w)``: offsets around the coarser level's depth,
        upsampled, spaced by the depth change that moves its projection ``pixel_interval`` pixels in the
        sources. Differentiable in ``coarser_depth``."""
        depth_up = self._upsample(coarser_depth)
        with torch.no_grad():
            delta = self._residual_interval(depth_up.detach(), K, K_ref_inv, src_T_ref, depth_min, depth_max)
        return residual_hypotheses(depth_up, delta, self.n_residual, self.centred_residuals)

    def _residual_interval(
        self, depth: Tensor, K: Tensor, K_ref_inv: Tensor, src_T_ref: Tensor, depth_min: Tensor, depth_max: Tensor
    ) -> Tensor:
        """The spacing of the residual hypotheses: per pixel over all sources, capped at the depth range over
        ``n_residual``; with ``reference_compat`` the reference's one value per sample (its first source)."""
        B = depth.shape[0]
        if self.reference_compat:
            return reference_depth_interval(depth, K[:, 0], K[:, 1], src_T_ref[:, 0], self.pixel_interval).view(B, 1, 1)
        cap = ((depth_max - depth_min) / self.n_residual).view(B, 1, 1)
        return pixel_depth_interval(depth, K[:, 0], K[:, 1:], src_T_ref, self.pixel_interval, cap, K_ref_inv)

    def extra_repr(self) -> str:
        return (
            f"n_levels={self.n_levels}, n_planes={self.n_planes}, n_residual={self.n_residual}, "
            f"pixel_interval={self.pixel_interval}, reference_compat={self.reference_compat}, "
            f"inference_batch_norm={self.inference_batch_norm!r}"
        )
