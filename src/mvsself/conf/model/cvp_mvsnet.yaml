# CVP-MVSNet backbone (mvsself.models.CVPMVSNet). Every constructor argument is listed here and
# equals the code's default (the reference architecture, 551,585 parameters); a test keeps the two
# in agreement. Override from the command line, e.g. `model.n_levels=3 model.reference_compat=true`.
_target_: mvsself.models.CVPMVSNet
# Pyramid levels for training (paper / reference: 2 at 160x128); inference may pass more.
n_levels: 2
# Fronto-parallel planes at the coarsest level, uniform in [depth_min, depth_max] per sample.
n_planes: 48
# Per-pixel hypotheses d_up + k * delta, k = -n/2 .. n/2 - 1, at every finer level.
n_residual: 8
# delta: hypotheses this many source-image pixels apart along the epipolar lines.
pixel_interval: 1.0
# Residual offsets k + 1/2, symmetric about the upsampled depth (the reference's k = -n/2 .. n/2 - 1 average
# -1/2). Not the default: with them one self-training round of the built-in demo helped seed 1 (held-out
# 9.73 -> 6.12 mm, cloud 1.443 -> 1.311) but not seeds 2 and 3 (clouds 1.437 -> 1.844, 1.336 -> 1.436;
# docs/results.md).
centred_residuals: false
# Depth upsampling between levels (the reference: bicubic).
upsample_mode: bicubic
# The 2D CNN's nine layers and the 3D U-Net's three widths.
feature_channels: [64, 64, 64, 32, 32, 32, 16, 16, 16]
regularizer_channels: [16, 32, 64]
# Reproduce the reference code's numerics, defects included (off: the corrected model).
reference_compat: false
# Sizes not divisible by 2**n_levels are padded at the bottom/right (F.pad mode), outputs cropped back.
pad_mode: replicate
# Speed-only execution choices (channels-last, CPU layout fix, batch norm folded into the convolutions
# when inference_batch_norm=running).
fast_kernels: true
# Autocast the convolutions while training: null (fp32), a dtype name (bfloat16), or auto
# (bfloat16 on CPUs with native bf16 units, AMX / AVX512-BF16, and on CUDA GPUs with bf16, Ampere and
# later; fp32 elsewhere). float16 trains only with trainer.precision=16-mixed (its gradient scaler). fp32 by default
# because bf16 *training* is not bit-reproducible run to run on such CPUs (its first backward
# passes vary), while bf16 *inference* is: pseudo-label inference and evaluation use auto
# (pseudo.callback.labeler.inference.autocast, eval.autocast). auto here trains ~1.8x faster.
conv_autocast: null
# How the U-Net's batch norms normalise outside training (pseudo-label inference, evaluation):
# running (PyTorch's eval mode: running statistics of training, averaged over the 48-plane coarse
# and the 8-hypothesis residual volumes alike) or batch (each inferred batch's own statistics, as a
# training step at batch size 1 normalises it, and as the reference's evaluation runs).
inference_batch_norm: batch
