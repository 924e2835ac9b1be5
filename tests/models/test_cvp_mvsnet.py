"""CVP-MVSNet: architecture contract, shapes, numerics of its parts, compatibility switches."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from mvsself.geometry.cameras import scale_intrinsics, unproject
from mvsself.geometry.hypotheses import pixel_depth_interval, plane_sweep_depths, residual_hypotheses
from mvsself.geometry.warping import relative_pose, sample_source, warp_by_depth, warp_by_homography
from mvsself.models import (
    CVPMVSNet,
    CVPMVSNetOutput,
    expected_depth,
    level_intrinsics,
    photometric_confidence,
    variance_cost,
    variance_cost_pieces,
)

REFERENCE_NAMES = Path(__file__).resolve().parents[3] / "shared" / "reference_cvp_mvsnet_state_dict.txt"


def run(model, batch, **kw) -> CVPMVSNetOutput:
    return model(**batch, **kw)


# ----------------------------------------------------------------------------- architecture contract
def test_default_model_has_the_reference_parameter_count():
    model = CVPMVSNet()
    assert sum(p.numel() for p in model.parameters() if p.requires_grad) == 551_585


@pytest.mark.skipif(not REFERENCE_NAMES.exists(), reason="shared reference state-dict listing not available")
def test_state_dict_names_and_shapes_match_the_reference_exactly():
    expected = []
    for line in REFERENCE_NAMES.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, shape = line.split("\t")
            expected.append((name, shape.strip()))
    ours = [(k, str(tuple(v.shape))) for k, v in CVPMVSNet().state_dict().items()]
    assert ours == expected


def test_invalid_settings_are_rejected(batch_factory):
    with pytest.raises(ValueError):
        CVPMVSNet(n_planes=47)
    with pytest.raises(ValueError):
        CVPMVSNet(n_residual=7)
    with pytest.raises(ValueError):
        CVPMVSNet(n_levels=0)
    with pytest.raises(ValueError):
        CVPMVSNet(conv_autocast="bf16")
    b = batch_factory(V=2, H=16, W=16)
    one_view = {k: (v[:, :1] if k in ("images", "intrinsics", "extrinsics") else v) for k, v in b.items()}
    with pytest.raises(ValueError):
        CVPMVSNet(n_planes=8)(**one_view, n_levels=1)


# ----------------------------------------------------------------------------- shapes
@pytest.mark.parametrize(
    ("B", "V", "H", "W", "L"),
    [(1, 2, 48, 64, 1), (2, 3, 48, 64, 2), (1, 4, 64, 80, 3), (1, 3, 150, 200, 4), (2, 2, 37, 51, 2)],
)
def test_output_shapes_over_sizes_levels_and_views(batch_factory, B, V, H, W, L):
    torch.manual_seed(0)
    model = CVPMVSNet(n_planes=8, n_residual=4)
    batch = batch_factory(B=B, V=V, H=H, W=W)
    out = run(model, batch, n_levels=L)
    sizes = [(math.ceil(H / 2**lv), math.ceil(W / 2**lv)) for lv in range(L)]
    assert [tuple(d.shape) for d in out.depths] == [(B, *s) for s in sizes]
    assert out.depth.shape == (B, H, W)
    assert out.confidence.shape == (B, H, W)
    planes = [8 if lv == L - 1 else 4 for lv in range(L)]
    assert [tuple(p.shape) for p in out.prob_volumes] == [(B, n, *s) for n, s in zip(planes, sizes, strict=True)]
    assert [tuple(h.shape) for h in out.hypotheses] == [(B, n, *s) for n, s in zip(planes, sizes, strict=True)]
    assert [tuple(i.shape) for i in out.images] == [(B, V, 3, *s) for s in sizes]
    assert [tuple(k.shape) for k in out.intrinsics] == [(B, V, 3, 3)] * L
    for p in out.prob_volumes:
        torch.testing.assert_close(p.sum(1), torch.ones_like(p[:, 0]))
    assert ((out.confidence >= 0) & (out.confidence <= 1 + 1e-6)).all()
    for d in out.depths:
        assert torch.isfinite(d).all()


def test_odd_size_is_padded_not_distorted(batch_factory):
    """200x150 with 4 levels (like 1600x1200 with 5): padding bottom/right keeps K, outputs come back cropped."""
    torch.manual_seed(0)
    model = CVPMVSNet(n_planes=8).eval()
    batch = batch_factory(H=150, W=200)
    with torch.no_grad():
        out = run(model, batch, n_levels=4)
        padded = dict(batch)
        x = batch["images"].flatten(0, 1)
        padded["images"] = F.pad(x, (0, 8, 0, 10), mode="replicate").view(1, 3, 3, 160, 208)
        ref = run(model, padded, n_levels=4)
    assert out.depth.shape == (1, 150, 200)
    torch.testing.assert_close(out.depth, ref.depth[:, :150, :200])
    torch.testing.assert_close(out.depths[3], ref.depths[3][:, :19, :25])
    torch.testing.assert_close(out.confidence, ref.confidence[:, :150, :200])


def test_more_levels_at_inference_with_the_same_weights(batch_factory):
    model = CVPMVSNet(n_levels=2, n_planes=8).eval()
    batch = batch_factory(H=64, W=80)
    with torch.no_grad():
        assert len(run(model, batch).depths) == 2
        assert len(run(model, batch, n_levels=4).depths) == 4


def test_level_images_and_intrinsics(batch_factory):
    model = CVPMVSNet(n_planes=8)
    batch = batch_factory(H=48, W=64)
    out = run(model, batch, n_levels=2)
    torch.testing.assert_close(out.images[0], batch["images"])
    torch.testing.assert_close(out.images[1], F.avg_pool2d(batch["images"].flatten(0, 1), 2).view(1, 3, 3, 24, 32))
    torch.testing.assert_close(out.intrinsics[1], scale_intrinsics(batch["intrinsics"], 0.5, 0.5))


# ----------------------------------------------------------------------------- dtype, autograd, memory modes
def test_float64_inputs_give_float64_outputs(batch_factory):
    model = CVPMVSNet(n_planes=8).double().eval()
    with torch.no_grad():
        out = run(model, batch_factory(H=32, W=32, dtype=torch.float64), n_levels=2)
    assert out.depth.dtype == torch.float64 and out.confidence.dtype == torch.float64


def test_gradients_reach_every_parameter_through_depths_and_volumes(batch_factory):
    torch.manual_seed(0)
    model = CVPMVSNet(n_planes=8)
    out = run(model, batch_factory(H=32, W=48), n_levels=2)
    assert out.hypotheses[0].requires_grad  # through the upsampled coarse depth
    loss = sum(d.mean() for d in out.depths) + sum(
        (p * h).mean() for p, h in zip(out.prob_volumes, out.hypotheses, strict=True)
    )
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing


def test_volumes_are_dropped_without_autograd_and_results_unchanged(batch_factory):
    model = CVPMVSNet(n_planes=8).eval()
    batch = batch_factory(H=32, W=48)
    with torch.no_grad():
        lean = run(model, batch, n_levels=2)
        full = run(model, batch, n_levels=2, keep_volumes=True)
    assert lean.prob_volumes == [] and lean.hypotheses == []
    assert len(full.prob_volumes) == 2
    torch.testing.assert_close(lean.depth, full.depth)
    torch.testing.assert_close(lean.confidence, full.confidence)


@pytest.mark.parametrize("train", [False, True])
@pytest.mark.parametrize("B", [1, 2])
def test_fast_kernels_do_not_change_the_numbers(batch_factory, train, B):
    """Channels-last, permuted spatial axes (B = 1 on CPU) and folded batch norm are speed-only."""
    torch.manual_seed(0)
    fast = CVPMVSNet(n_planes=8, inference_batch_norm="running").train(train)  # eval: folded running statistics
    plain = CVPMVSNet(n_planes=8, fast_kernels=False, inference_batch_norm="running").train(train)
    plain.load_state_dict(fast.state_dict())
    for m in (fast, plain):  # non-trivial batch-norm statistics for the eval-mode folding
        for bn in m.modules():
            if isinstance(bn, torch.nn.BatchNorm3d):
                torch.manual_seed(1)
                bn.running_mean.uniform_(-0.1, 0.1)
                bn.running_var.uniform_(0.5, 2.0)
    batch = batch_factory(B=B, H=48, W=64)
    a, b = run(fast, batch, n_levels=2), run(plain, batch, n_levels=2)
    for x, y in zip(a.depths + a.prob_volumes, b.depths + b.prob_volumes, strict=True):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("fast", [True, False])
def test_batch_norm_on_the_batch_statistics_outside_training(batch_factory, fast):
    """``inference_batch_norm="batch"``: eval mode normalises as a training step does (same depths, without
    autograd), never touches the running statistics, and differs from the running-statistics eval."""
    torch.manual_seed(0)
    net = CVPMVSNet(n_planes=8, fast_kernels=fast, inference_batch_norm="batch")
    for bn in net.modules():
        if isinstance(bn, torch.nn.BatchNorm3d):
            bn.running_mean.uniform_(-0.5, 0.5)
            bn.running_var.uniform_(0.2, 3.0)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    batch = batch_factory(B=1, H=32, W=32)
    with torch.no_grad():
        evaluated = run(net.eval(), batch, n_levels=2).depth
    assert all(torch.equal(v, before[k]) for k, v in net.state_dict().items())
    trained = run(net.train(), batch, n_levels=2).depth.detach()
    torch.testing.assert_close(evaluated, trained, rtol=1e-5, atol=1e-4)
    net.load_state_dict(before)
    net.inference_batch_norm = "running"
    with torch.no_grad():
        running = run(net.eval(), batch, n_levels=2).depth
    assert (running - evaluated).abs().max() > 1e-3
    with pytest.raises(ValueError, match="inference_batch_norm"):
        CVPMVSNet(inference_batch_norm="own")


def test_conv_autocast_runs_and_returns_the_input_dtype(batch_factory):
    model = CVPMVSNet(n_planes=8, conv_autocast="bfloat16").eval()
    with torch.no_grad():
        out = run(model, batch_factory(H=32, W=32), n_levels=2)
    assert out.depth.dtype == torch.float32 and torch.isfinite(out.depth).all()


# ----------------------------------------------------------------------------- parts with known answers
def test_variance_cost_default_and_reference_aliasing():
    ref = torch.full((1, 1, 1, 1, 1), 2.0)
    warped = [torch.full((1, 1, 2, 1, 1), 1.0), torch.full((1, 1, 2, 1, 1), 3.0)]
    torch.testing.assert_close(variance_cost(ref, warped), torch.full((1, 1, 2, 1, 1), 2.0 / 3.0))
    # Reference defect: the sum holds ref^2: mean = (4 + 1 + 3) / 3, mean of squares = (4 + 1 + 9) / 3.
    compat = variance_cost(ref, iter(warped), reference_compat=True)
    torch.testing.assert_close(compat, torch.full((1, 1, 2, 1, 1), 14 / 3 - (8 / 3) ** 2))
    with pytest.raises(ValueError):
        variance_cost(ref, [])


def test_variance_cost_in_place_accumulation_is_autograd_safe():
    torch.manual_seed(0)
    ref = torch.randn(1, 2, 1, 3, 4, dtype=torch.float64, requires_grad=True)
    ws = [torch.randn(1, 2, 3, 3, 4, dtype=torch.float64, requires_grad=True) for _ in range(3)]

    def naive(r, *w):
        stack = torch.stack([r.expand_as(w[0]), *w])
        return stack.var(0, unbiased=False)

    torch.testing.assert_close(variance_cost(ref, ws), naive(ref, *ws))
    assert torch.autograd.gradcheck(lambda r, *w: variance_cost(r, list(w)), (ref, *ws))


@pytest.mark.parametrize("piece_bytes", [1 << 30, 2 * 4 * 3 * 5 * 4, 2 * 4 * 5 * 4])  # all, 2 planes, 1 row
@pytest.mark.parametrize("compat", [False, True])
def test_variance_from_pieces_equals_the_whole(piece_bytes, compat):
    torch.manual_seed(0)
    ref = torch.randn(2, 4, 1, 3, 5)
    ws = [torch.randn(2, 4, 6, 3, 5) for _ in range(3)]

    def piece(i, d0, d1, r0, r1):
        assert (d1 - d0) * (r1 - r0) * 2 * 4 * 5 * 4 <= max(piece_bytes, 2 * 4 * 5 * 4)
        return ws[i - 1][:, :, d0:d1, r0:r1]

    with torch.no_grad():
        got = variance_cost_pieces(
            ref, 3, 6, piece, reference_compat=compat, memory_format=torch.channels_last_3d, piece_bytes=piece_bytes
        )
    assert got.is_contiguous(memory_format=torch.channels_last_3d)
    torch.testing.assert_close(got, variance_cost(ref, ws, reference_compat=compat))


def test_inference_path_equals_the_autograd_path(batch_factory):
    """Without autograd the cost volumes are built from small pieces; the numbers are the same."""
    model = CVPMVSNet(n_planes=8).eval()
    batch = batch_factory(H=48, W=64)
    with torch.no_grad():
        lean = run(model, batch, n_levels=2)
    full = run(model, batch, n_levels=2)
    torch.testing.assert_close(lean.depth, full.depth.detach(), rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(lean.confidence, full.confidence, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("compat", [False, True])
@pytest.mark.parametrize("grad", [True, False])
def test_the_reference_inverse_is_computed_once_a_level_not_once_a_warp(batch_factory, monkeypatch, compat, grad):
    """Hundreds of warps a view at 1600x1200 each inverted K_ref (a host sync on CUDA); now one inverse a level
    (and, without autograd, one a row band that the pieces start at), with the same depths bit for bit."""
    import mvsself.models.cvp_mvsnet as cvp

    torch.manual_seed(0)
    model = CVPMVSNet(n_planes=8, reference_compat=compat)
    batch = batch_factory(B=2, H=48, W=64)
    calls = []
    inverse = torch.linalg.inv

    def counted(A):
        calls.append(A.dtype)
        return inverse(A)

    def small_pieces(*args, **kwargs):  # 3 row bands at level 0: rows 0, 16 and 32
        return pieces(*args, **{**kwargs, "piece_bytes": 2 * 16 * 64 * 4 * 16})

    with torch.set_grad_enabled(grad):
        plain = run(model, batch, n_levels=2)
        pieces = cvp.variance_cost_pieces
        monkeypatch.setattr(cvp, "variance_cost_pieces", small_pieces)
        monkeypatch.setattr(torch.linalg, "inv", counted)
        counted_run = run(model, batch, n_levels=2)
    compat_spacing = [torch.float64] if compat else []  # reference_depth_interval's own, in float64
    bands = [torch.float32] * 2 if not grad else []  # level 0's rows 16: and 32:
    assert sorted(calls, key=str) == sorted([torch.float32] * 2 + bands + compat_spacing, key=str)
    if grad:
        assert all(torch.equal(a, b) for a, b in zip(plain.depths, counted_run.depths, strict=True))


def test_cost_volume_pieces_are_small_on_cpu_and_large_elsewhere():
    from mvsself.models.cvp_mvsnet import cost_piece_bytes

    assert cost_piece_bytes(torch.device("cpu")) == 16 << 20
    assert cost_piece_bytes(torch.device("cuda", 1)) == cost_piece_bytes("cuda") == 256 << 20


def test_photometric_confidence_known_values():
    D = 8
    one_hot = F.one_hot(torch.tensor([[[0, 5]]]), D).permute(0, 3, 1, 2).float()  # (1, D, 1, 2)
    torch.testing.assert_close(photometric_confidence(one_hot), torch.ones(1, 1, 2))
    uniform = torch.full((1, D, 1, 1), 1.0 / D)  # expected index 3.5 -> window 2..5
    torch.testing.assert_close(photometric_confidence(uniform), torch.full((1, 1, 1), 0.5))
    two = torch.zeros(1, D, 1, 1)
    two[0, 0], two[0, 7] = 0.5, 0.5  # expected index 3.5: neither peak is in the window
    torch.testing.assert_close(photometric_confidence(two), torch.zeros(1, 1, 1))


def test_expected_depth():
    prob = torch.tensor([0.25, 0.75]).view(1, 2, 1, 1)
    torch.testing.assert_close(
        expected_depth(prob, torch.tensor([2.0, 4.0]).view(1, 2, 1, 1)), torch.full((1, 1, 1), 3.5)
    )


def test_level_intrinsics_default_and_reference():
    K = torch.tensor([[100.0, 0.0, 63.5], [0.0, 100.0, 47.5], [0.0, 0.0, 1.0]])
    torch.testing.assert_close(level_intrinsics(K, 1), scale_intrinsics(K, 0.5, 0.5))
    assert level_intrinsics(K, 1)[0, 2] == 31.5  # pixel centres: (63.5 + 0.5) / 2 - 0.5
    assert level_intrinsics(K, 1, reference_compat=True)[0, 2] == 31.75  # the reference's K / 2


def _render_plane(texture, K_ref, K_src, ref_T_src, z0):
    """The view from a source camera of the plane z = z0 (reference frame) carrying ``texture`` (reference view)."""
    H, W = texture.shape[-2:]
    rays = unproject(torch.ones(1, H, W), K_src)  # (1, H, W, 3) source-frame rays with z = 1
    R, t = ref_T_src[:3, :3], ref_T_src[:3, 3]
    dirs = rays @ R.T  # in the reference frame; the source centre is t
    pts = t + ((z0 - t[2]) / dirs[..., 2]).unsqueeze(-1) * dirs
    uv = (pts @ K_ref.T)[..., :2] / pts[..., 2:]
    return sample_source(texture, uv.unsqueeze(1))[:, :, 0]


def test_variance_cost_is_lowest_at_the_true_plane_of_a_textured_scene(batch_factory):
    """Warping + variance: views of a textured fronto-parallel plane at z0 agree only at the plane z0."""
    H, W, z0 = 48, 64, 4.0
    b = batch_factory(V=3, H=H, W=W)
    g = torch.Generator().manual_seed(3)
    texture = F.interpolate(torch.rand(1, 3, 12, 16, generator=g), size=(H, W), mode="bicubic", align_corners=False)
    K, E = b["intrinsics"], b["extrinsics"]
    src_T_ref = relative_pose(E[:, :1], E[:, 1:])
    ref_T_src = relative_pose(E[:, 1:], E[:, :1])
    views = [_render_plane(texture, K[0, 0], K[0, i], ref_T_src[0, i - 1], z0) for i in (1, 2)]
    planes = torch.linspace(2.5, 5.5, 13).view(1, -1)
    warped = [warp_by_homography(views[i], K[:, 0], K[:, i + 1], src_T_ref[:, i], planes) for i in range(2)]
    cost = variance_cost(texture.unsqueeze(2), warped)[0].mean(0)[:, 12:-12, 12:-12].mean((-2, -1))  # (D,)
    assert planes[0, cost.argmin()].item() == pytest.approx(z0)
    assert cost.min() < 0.1 * cost.median()


# ----------------------------------------------------------------------------- reference compatibility
def test_reference_compat_uses_sample_zero_depth_range(batch_factory):
    batch = batch_factory(B=2, H=32, W=32)
    batch["depth_min"] = torch.tensor([2.0, 3.0])
    batch["depth_max"] = torch.tensor([6.0, 9.0])
    ours = run(CVPMVSNet(n_planes=8), batch, n_levels=1)
    compat = run(CVPMVSNet(n_planes=8, reference_compat=True), batch, n_levels=1)
    torch.testing.assert_close(ours.hypotheses[0][1, :, 0, 0], torch.linspace(3.0, 9.0, 8))
    torch.testing.assert_close(compat.hypotheses[0][1, :, 0, 0], torch.linspace(2.0, 6.0, 8))


def test_centred_residual_hypotheses_are_symmetric_about_the_upsampled_depth(batch_factory):
    batch = batch_factory(B=1, H=32, W=32)
    for centred, shift in ((True, 0.0), (False, -0.5)):
        torch.manual_seed(0)
        net = CVPMVSNet(n_planes=8, centred_residuals=centred)
        out = run(net, batch, n_levels=2)
        finer = out.hypotheses[0]  # (B, n, H, W) around the upsampled coarse depth
        step = finer[:, 1] - finer[:, 0]
        upsampled = net._upsample(out.depths[1])
        torch.testing.assert_close(finer.mean(1), upsampled + shift * step)
    assert not CVPMVSNet(n_planes=8, centred_residuals=True, reference_compat=True).centred_residuals


def test_reference_compat_residual_interval_is_one_number_per_sample(batch_factory):
    batch = batch_factory(B=2, H=32, W=48)
    ours = run(CVPMVSNet(n_planes=8), batch, n_levels=2)
    compat = run(CVPMVSNet(n_planes=8, reference_compat=True), batch, n_levels=2)
    step_ours = ours.hypotheses[0][:, 1] - ours.hypotheses[0][:, 0]
    step_compat = compat.hypotheses[0][:, 1] - compat.hypotheses[0][:, 0]
    assert step_ours.flatten(1).std(1).min() > 0  # per pixel
    torch.testing.assert_close(step_compat, step_compat[:, :1, :1].expand_as(step_compat))  # per sample


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu(batch_factory):
    """1e-3 holds for float32 convolutions; PyTorch lets cuDNN use TF32 by default (10-bit mantissas, errors of
    ~1e-3 relative through 20 layers), so it is off here, and cuDNN picks deterministic algorithms. (The
    geometry's matrix products never use TF32: mvsself.geometry.precision.)"""
    torch.manual_seed(0)
    model = CVPMVSNet(n_planes=8).eval()
    batch = batch_factory(H=48, W=64)
    with (
        torch.no_grad(),
        torch.backends.cudnn.flags(enabled=True, benchmark=False, deterministic=True, allow_tf32=False),
    ):
        cpu = run(model, batch, n_levels=2)
        gpu = run(model.cuda(), {k: v.cuda() for k, v in batch.items()}, n_levels=2)
    assert gpu.depth.device.type == "cuda"
    torch.testing.assert_close(gpu.depth.cpu(), cpu.depth, rtol=1e-3, atol=1e-3)


def test_small_batch_one_volumes_run_permuted_with_the_same_numbers():
    """(1, 16, 4, 48, 64) would hit PyTorch's slow native Conv3d: it is run as (N, C, H, W, D) instead."""
    from mvsself.models.cvp_mvsnet import CostRegularizer

    torch.manual_seed(0)
    fast, plain = CostRegularizer(), CostRegularizer(fast_kernels=False)
    plain.load_state_dict(fast.state_dict())
    x = torch.randn(1, 16, 4, 48, 64)
    assert fast._use_permuted(x) and not plain._use_permuted(x)
    assert not fast._use_permuted(x.expand(2, -1, -1, -1, -1))  # batch 2 always gets oneDNN
    torch.testing.assert_close(fast(x), plain(x), rtol=1e-4, atol=1e-4)  # train mode
    # Gradients in eval mode (train-mode batch norm at random init amplifies float32 rounding in
    # both layouts alike: about 2 % of the largest input gradient against float64).
    fast.eval(), plain.eval()
    xa, xb = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    ya, yb = fast(xa), plain(xb)
    torch.testing.assert_close(ya, yb, rtol=1e-4, atol=1e-4)
    g = torch.randn_like(ya)
    (ya * g).sum().backward()
    (yb * g).sum().backward()
    torch.testing.assert_close(xa.grad, xb.grad, rtol=1e-3, atol=1e-4)
    torch.testing.assert_close(fast.conv2.conv.weight.grad, plain.conv2.conv.weight.grad, rtol=1e-3, atol=1e-3)


# ----------------------------------------------------------------------------- forward as its documented steps
def _forward_step_by_step(model: CVPMVSNet, batch: dict, n_levels: int) -> CVPMVSNetOutput:
    """The forward pass written out level by level from the public building blocks, with autograd (whole warps,
    no pieces), for the default options: a slow path to hold :meth:`CVPMVSNet.forward` to, bit for bit."""
    images, intrinsics = batch["images"], batch["intrinsics"]
    B, V, _, H, W = images.shape
    d_min, d_max = batch["depth_min"], batch["depth_max"]
    feats_per_level = model.view_features(images, n_levels)
    src_T_ref = relative_pose(batch["extrinsics"][:, :1], batch["extrinsics"][:, 1:])
    depths, probs, hypos = {}, {}, {}
    for level in reversed(range(n_levels)):
        feats = feats_per_level[level]
        h, w = feats[0].shape[-2:]
        K = level_intrinsics(intrinsics, level)
        K_ref_inv = torch.linalg.inv(K[:, 0])
        camera = [(feats[i], K[:, 0], K[:, i], src_T_ref[:, i - 1]) for i in range(1, V)]
        if level == n_levels - 1:
            planes = plane_sweep_depths(d_min, d_max, model.n_planes)
            warped = [warp_by_homography(*c, planes, h, w, False, K_ref_inv) for c in camera]
            hypo = planes[:, :, None, None]
        else:
            up = F.interpolate(depths[level + 1][:, None], scale_factor=2, mode="bicubic", align_corners=False)[:, 0]
            with torch.no_grad():
                cap = ((d_max - d_min) / model.n_residual).view(B, 1, 1)
                delta = pixel_depth_interval(up.detach(), K[:, 0], K[:, 1:], src_T_ref, 1.0, cap, K_ref_inv)
            hypo = residual_hypotheses(up, delta, model.n_residual)
            warped = [warp_by_depth(*c, hypo.detach(), False, K_ref_inv) for c in camera]
        cost = variance_cost(feats[0].unsqueeze(2), warped, memory_format=torch.channels_last_3d)
        probs[level] = torch.softmax(model.cost_reg_refine(cost), dim=1)
        depths[level] = expected_depth(probs[level], hypo)
        hypos[level] = hypo.expand(B, -1, h, w)
    size = [(math.ceil(H / 2**level), math.ceil(W / 2**level)) for level in range(n_levels)]
    return CVPMVSNetOutput(
        depths=[depths[lv][..., :h, :w] for lv, (h, w) in enumerate(size)],
        confidence=photometric_confidence(probs[0])[..., :H, :W],
        prob_volumes=[probs[lv][..., :h, :w] for lv, (h, w) in enumerate(size)],
        hypotheses=[hypos[lv][..., :h, :w] for lv, (h, w) in enumerate(size)],
    )


@pytest.mark.parametrize("n_levels", [2, 3])
def test_forward_equals_its_steps_written_out_bit_for_bit(batch_factory, n_levels):
    """Training mode, 2 samples of 3 views, a size that is padded (42x54 -> 48x56 at 3 levels): every level's
    depth, probabilities and hypotheses, the confidence, and the parameters' gradients are the same bits (and
    the probabilities the same on the inference path, without autograd)."""
    torch.manual_seed(0)
    model = CVPMVSNet(n_planes=8, n_residual=4)
    batch = batch_factory(B=2, H=42, W=54)

    def loss(out):
        return sum(d.sum() for d in out.depths) + sum((p * p).sum() for p in out.prob_volumes)

    # The gradient of a shared module sums its uses in the graph's node order: so both paths get their features
    # from view_features (all levels at once), whereas forward computes its own a level at a time.
    got = run(model, batch, n_levels=n_levels, features=model.view_features(batch["images"], n_levels))
    with torch.no_grad():
        own_features = run(model, batch, n_levels=n_levels, keep_volumes=True)
    assert all(torch.equal(a, b) for a, b in zip(got.prob_volumes, own_features.prob_volumes, strict=True))
    loss(got).backward()
    got_grads = [p.grad.clone() for p in model.parameters()]
    model.zero_grad()
    want = _forward_step_by_step(model, batch, n_levels)
    loss(want).backward()
    for name in ("depths", "prob_volumes", "hypotheses"):
        assert len(getattr(got, name)) == n_levels
        for level, (a, b) in enumerate(zip(getattr(got, name), getattr(want, name), strict=True)):
            assert a.shape == b.shape and torch.equal(a, b), (name, level)
    coarsest = {2: (21, 27), 3: (11, 14)}[n_levels]  # ceil(42 / 2**l) x ceil(54 / 2**l)
    assert got.depth.shape == (2, 42, 54) and got.depths[-1].shape[-2:] == coarsest
    assert torch.equal(got.confidence, want.confidence)
    assert all(torch.equal(a, p.grad) for a, p in zip(got_grads, model.parameters(), strict=True))


def test_output_cropped_to_the_top_left_of_every_level():
    depths = [torch.arange(2 * 8 * 12.0).view(2, 8, 12), torch.arange(2 * 4 * 6.0).view(2, 4, 6)]
    images = [torch.rand(2, 3, 3, 8, 12), torch.rand(2, 3, 3, 4, 6)]
    K = [torch.eye(3).expand(2, 3, 3, 3), 0.5 * torch.eye(3).expand(2, 3, 3, 3)]
    padded = CVPMVSNetOutput(depths=depths, confidence=depths[0] / 100, intrinsics=K, images=images)
    out = padded.cropped(7, 9)
    assert [tuple(d.shape) for d in out.depths] == [(2, 7, 9), (2, 4, 5)]  # ceil(7 / 2) x ceil(9 / 2) at level 1
    assert torch.equal(out.depths[0], depths[0][:, :7, :9]) and torch.equal(out.depths[1], depths[1][:, :, :5])
    assert out.depth[1, 6, 8].item() == 96 + 6 * 12 + 8  # sample 1, row 6, column 8 of the 8 x 12 level
    assert torch.equal(out.confidence, depths[0][:, :7, :9] / 100)
    assert out.images[1].shape == (2, 3, 3, 4, 5) and torch.equal(out.images[1], images[1][..., :5])
    assert out.intrinsics is K  # a top-left crop keeps the origin
    assert out.prob_volumes == [] and out.hypotheses == []  # not kept stays not kept
    assert out.depths[0].data_ptr() == depths[0].data_ptr()  # views, not copies


@pytest.mark.parametrize("compat", [False, True])
def test_source_warps_pick_the_warp_by_the_hypotheses_shape_and_cut_pieces(batch_factory, compat):
    """(B, D) planes go through the homography warp, (B, D, h, w) depths through the projection; a piece of
    hypotheses d0:d1 and rows r0:r1 is that part of the whole warp."""
    from mvsself.models.cvp_mvsnet import SourceWarps

    batch = batch_factory(B=2, H=12, W=16)
    torch.manual_seed(0)
    feats = [torch.randn(2, 4, 12, 16) for _ in range(3)]
    K = batch["intrinsics"]
    K_inv = torch.linalg.inv(K[:, 0])
    src_T_ref = relative_pose(batch["extrinsics"][:, :1], batch["extrinsics"][:, 1:])
    planes = plane_sweep_depths(batch["depth_min"], batch["depth_max"], 6)
    per_pixel = 2.0 + 4.0 * torch.rand(2, 5, 12, 16)
    by_planes = SourceWarps(feats, K, K_inv, src_T_ref, planes, reference_compat=compat)
    by_pixel = SourceWarps(feats, K, K_inv, src_T_ref, per_pixel, reference_compat=compat)
    for i in (1, 2):
        camera = (feats[i], K[:, 0], K[:, i], src_T_ref[:, i - 1])
        whole = warp_by_homography(*camera, planes, 12, 16, compat, K_inv)
        assert torch.equal(by_planes(i), whole)
        torch.testing.assert_close(by_planes(i, 2, 4, 5, 9), whole[:, :, 2:4, 5:9], rtol=1e-5, atol=1e-5)
        whole = warp_by_depth(*camera, per_pixel, compat, K_inv)
        assert torch.equal(by_pixel(i), whole)
        torch.testing.assert_close(by_pixel(i, 1, 3, 4, 12), whole[:, :, 1:3, 4:12], rtol=1e-5, atol=1e-5)
