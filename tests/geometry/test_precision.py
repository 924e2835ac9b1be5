"""The geometry keeps full float32 precision under autocast (Lightning's bf16-mixed / 16-mixed) and TF32
settings: a DTU-sized view (1600x1200 px) whose coordinates bfloat16 would round to 8 px."""

import math

import pytest
import torch

from mvsself.geometry.cameras import crop_intrinsics, project, transform_points, unproject
from mvsself.geometry.hypotheses import epipolar_pixel_rate, pixel_depth_interval, reference_depth_interval
from mvsself.geometry.precision import full_precision, full_precision_context
from mvsself.geometry.warping import (
    apply_homographies,
    plane_homographies,
    project_depth_hypotheses,
    relative_pose,
    warp_by_depth,
    warp_by_homography,
)

H, W = 1200, 1600


def _dtu_like(n_src=2):
    """Float32 DTU-like cameras: f ~ 2890 px, sources turned ~10 degrees about a point 650 mm away."""
    K = torch.tensor([[2892.3, 0.0, 823.2], [0.0, 2883.2, 619.1], [0.0, 0.0, 1.0]])
    extrinsics = [torch.eye(4)]
    for i in range(1, n_src + 1):
        a = 0.17 * i * (-1) ** i
        R = torch.tensor([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])
        centre = torch.tensor([650.0 * math.sin(a), 3.0 * i, 650.0 * (1 - math.cos(a))])
        E = torch.eye(4)
        E[:3, :3], E[:3, 3] = R, -R @ centre
        extrinsics.append(E)
    E = torch.stack(extrinsics)[None]  # (1, V, 4, 4)
    src_T_ref = relative_pose(E[:, :1], E[:, 1:])  # (1, N, 4, 4)
    return K[None], K.expand(1, n_src, 3, 3), src_T_ref


def _depth(h=H, w=W):
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    return (600.0 + 80.0 * torch.sin(u / 211.0) * torch.cos(v / 157.0))[None]  # (1, h, w) mm


def _bf16_autocast():
    return torch.autocast("cpu", dtype=torch.bfloat16)


def _geometry(K_ref, K_src, src_T_ref, depth):
    """Every coordinate, homography and spacing the network and the loss compute, in one dict."""
    planes = torch.tensor([[425.0, 935.0]])
    Hs = plane_homographies(K_ref, K_src[:, 0], src_T_ref[:, 0], planes)
    hypotheses = torch.stack((depth - 2.0, depth + 2.0), dim=1)  # (1, 2, H, W)
    uv_depth, z = project_depth_hypotheses(hypotheses, K_ref, K_src[:, 1], src_T_ref[:, 1])
    rate, _ = epipolar_pixel_rate(depth, K_ref, K_src, src_T_ref)
    points = unproject(depth, K_ref).reshape(1, -1, 3)
    return {
        "homographies": Hs,
        "uv_planes": apply_homographies(Hs, H, W),
        "uv_depth": uv_depth,
        "z_depth": z,
        "epipolar_rate": rate,
        "pixel_depth_interval": pixel_depth_interval(depth, K_ref, K_src, src_T_ref, 1.0, 12.0),
        "reference_depth_interval": reference_depth_interval(depth, K_ref, K_src[:, 0], src_T_ref[:, 0]),
        "points": points,
        "uv_project": project(transform_points(src_T_ref[:, 0], points), K_src[:, 0])[0],
    }


def test_the_setup_would_show_bf16_geometry():
    """The same product of pixel coordinates and a homography in plain code under bf16 autocast is pixels off."""
    K_ref, K_src, src_T_ref = _dtu_like()
    Hs = plane_homographies(K_ref, K_src[:, 0], src_T_ref[:, 0], torch.tensor([[650.0]]))
    uv1 = torch.tensor([[1599.0, 1199.0, 1.0], [1024.0, 700.0, 1.0]])
    exact = uv1 @ Hs[0, 0].T
    with _bf16_autocast():
        rounded = uv1 @ Hs[0, 0].T
    assert rounded.dtype == torch.bfloat16
    error = ((rounded[:, :2] / rounded[:, 2:]).float() - exact[:, :2] / exact[:, 2:]).abs().max()
    assert error > 1.0  # px


def test_geometry_under_bf16_autocast_equals_float32_within_a_thousandth_of_a_pixel():
    inputs = (*_dtu_like(), _depth())  # made outside: the test's own matrix products would be bf16 inside
    exact = _geometry(*inputs)
    with _bf16_autocast():
        under = _geometry(*inputs)
    for name, value in exact.items():
        assert under[name].dtype == value.dtype == torch.float32, name
        if name.startswith("uv"):
            torch.testing.assert_close(under[name], value, rtol=0, atol=1e-3, msg=name)  # px
        assert torch.equal(under[name], value), name  # in fact bit for bit: autocast is off inside


def test_warps_under_bf16_autocast_sample_the_float32_coordinates():
    K_ref, K_src, src_T_ref = _dtu_like(1)
    K_rows = crop_intrinsics(K_ref, 0, 1100)  # the last 100 rows, where v and u are largest
    features = torch.rand(1, 2, H, W)
    depth = _depth()[:, 1100:]
    exact_h = warp_by_homography(features, K_rows, K_src[:, 0], src_T_ref[:, 0], torch.tensor([[650.0]]), 100, W)
    exact_d = warp_by_depth(features, K_rows, K_src[:, 0], src_T_ref[:, 0], depth[:, None])
    with _bf16_autocast():
        under_h = warp_by_homography(features, K_rows, K_src[:, 0], src_T_ref[:, 0], torch.tensor([[650.0]]), 100, W)
        under_d = warp_by_depth(features, K_rows, K_src[:, 0], src_T_ref[:, 0], depth[:, None])
    assert torch.equal(under_h, exact_h) and torch.equal(under_d, exact_d)


def test_half_precision_inputs_are_computed_and_returned_in_float32():
    K_ref, K_src, src_T_ref = _dtu_like(1)
    depth = _depth(8, 16)
    exact = pixel_depth_interval(depth, K_ref, K_src, src_T_ref)
    half = pixel_depth_interval(depth.bfloat16(), K_ref.bfloat16(), K_src, src_T_ref)
    assert half.dtype == torch.float32
    # only the inputs were rounded (depth to 8 bits: ~2 mm at 600 mm), not the computation
    torch.testing.assert_close(
        half, pixel_depth_interval(depth.bfloat16().float(), K_ref.bfloat16().float(), K_src, src_T_ref)
    )
    assert not torch.equal(half, exact)
    assert (
        pixel_depth_interval(depth.double(), K_ref.double(), K_src.double(), src_T_ref.double()).dtype == torch.float64
    )


NEW_API = hasattr(torch.backends.cuda.matmul, "fp32_precision")  # torch >= 2.9: per-backend settings


def _matmul_backends():
    return [b for b in (torch.backends.cuda.matmul, getattr(torch.backends.mkldnn, "matmul", None)) if b is not None]


def _cuda_matmul_tf32() -> bool:
    if NEW_API:
        return torch.backends.cuda.matmul.fp32_precision == "tf32"
    return torch.backends.cuda.matmul.allow_tf32


def _probe(seen):
    @full_precision
    def probe(x):
        seen["autocast"] = torch.is_autocast_enabled("cpu")
        seen["tf32"] = _cuda_matmul_tf32()
        seen["dtype"] = x.dtype
        return x

    return probe


def test_geometry_turns_lightnings_suggested_tf32_and_autocast_off_inside_and_restores_them():
    """``torch.set_float32_matmul_precision("high")``, as Lightning suggests on GPUs with tensor cores."""
    seen = {}
    torch.set_float32_matmul_precision("high")
    try:
        with _bf16_autocast():
            _probe(seen)(torch.ones(2, dtype=torch.bfloat16))
            assert torch.is_autocast_enabled("cpu")
        assert torch.get_float32_matmul_precision() == "high"  # restored, and still readable the legacy way
        assert _cuda_matmul_tf32()
    finally:
        torch.set_float32_matmul_precision("highest")
    assert seen == {"autocast": False, "tf32": False, "dtype": torch.float32}
    assert torch.get_float32_matmul_precision() == "highest"


@pytest.mark.skipif(not NEW_API, reason="torch < 2.9 has no per-backend fp32_precision")
def test_geometry_turns_tf32_set_per_backend_off_inside_and_restores_it():
    seen = {}
    saved = [(b, b.fp32_precision) for b in _matmul_backends()]
    try:
        for b, _ in saved:
            b.fp32_precision = "tf32"
        _probe(seen)(torch.ones(2))
        assert [b.fp32_precision for b, _ in saved] == ["tf32"] * len(saved)
    finally:
        for b, value in saved:
            b.fp32_precision = value
    assert seen == {"autocast": False, "tf32": False, "dtype": torch.float32}


@pytest.mark.parametrize("device_type", ["cpu", "meta"])
def test_the_context_accepts_devices_without_autocast(device_type):
    with full_precision_context(device_type):
        pass
