from __future__ import annotations

import math

import pytest
import torch


def make_batch(B=1, V=3, H=48, W=64, dtype=torch.float32, seed=0, depth_range=(2.0, 6.0)):
    """Random images with plausible cameras: sources on a small arc around the reference, looking at z ~ 4."""
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(B, V, 3, H, W, generator=g, dtype=dtype)
    f = 0.9 * W
    K = torch.tensor([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]], dtype=dtype)
    intrinsics = K.expand(B, V, 3, 3).clone()
    extrinsics = torch.eye(4, dtype=dtype).expand(B, V, 4, 4).clone()
    for v in range(1, V):
        angle = 0.2 * v * (-1) ** v
        c, s = math.cos(angle), math.sin(angle)
        R = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=dtype)
        centre = torch.tensor([4.0 * s, 0.05 * v, 4.0 * (1 - c)], dtype=dtype)  # on a circle around (0, 0, 4)
        extrinsics[:, v, :3, :3] = R
        extrinsics[:, v, :3, 3] = -R @ centre
    lo, hi = depth_range
    depth_min = torch.full((B,), lo, dtype=dtype) + 0.1 * torch.arange(B, dtype=dtype)
    depth_max = torch.full((B,), hi, dtype=dtype) + 0.5 * torch.arange(B, dtype=dtype)
    return {
        "images": images,
        "intrinsics": intrinsics,
        "extrinsics": extrinsics,
        "depth_min": depth_min,
        "depth_max": depth_max,
    }


@pytest.fixture
def batch_factory():
    return make_batch


@pytest.fixture(autouse=True)
def _one_intra_op_thread():
    """These tensors are tiny: one thread is as fast, and immune to a busy shared CPU.

    (Two OpenMP threads on a 2-core machine where another job holds a core make every small op
    wait for a time slice: the same tests then run ~10x slower.)
    """
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
