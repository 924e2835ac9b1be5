"""Helpers shared by the test modules (imported as ``support``; ``conftest`` names clash across folders)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from importlib.util import find_spec
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

import mvsself.conf  # noqa: F401  (registers the schemas the configs name: composing CONF by its folder needs them)
from mvsself.data.transforms import resize_depth
from mvsself.io import read_pfm
from mvsself.models.cvp_mvsnet import CVPMVSNetOutput

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "src" / "mvsself" / "conf"  # the configs live inside the package (pkg://mvsself.conf)
SHARED_DATA = ROOT.parent / "shared" / "data"
os.environ.setdefault("MVSSELF_ROOT", str(ROOT))


def tiny_generator(**overrides):
    """A synthetic dataset small enough to generate in about a second."""
    from mvsself.data.synthetic import GeneratorConfig

    params = dict(
        train_scans=[1],
        val_scans=[3],
        test_scans=[2],
        n_views=8,
        n_pair_sources=4,
        image_size=(64, 48),
        hr_factor=2,
        n_lights=2,
        test_light=1,
        gt_point_spacing=2.0,
    )
    params.update(overrides)
    return GeneratorConfig(**params)


def pycolmap_models(request: dict) -> dict:
    """``tests/pycolmap_models.py``'s answer to ``request`` (its docstring), from a process of its own; skips
    the test when pycolmap is not installed."""
    if find_spec("pycolmap") is None:
        pytest.skip("pycolmap (the photos extra) missing")
    script = Path(__file__).with_name("pycolmap_models.py")
    done = subprocess.run(
        [sys.executable, str(script), json.dumps(request, default=str)], capture_output=True, text=True, check=False
    )
    if done.returncode:
        raise RuntimeError(f"{script.name} ended with {done.returncode}: {done.stderr[-2000:]}")
    return json.loads(done.stdout.splitlines()[-1])


def write_log(path, poses: np.ndarray) -> None:
    """A Tanks and Temples ``.log`` trajectory: per camera ``i i 0`` and its 4x4 camera-to-world pose."""
    lines = []
    for i, pose in enumerate(poses):
        lines.append(f"{i} {i} 0")
        lines += [" ".join(f"{v:.17g}" for v in row) for row in pose]
    path.write_text("\n".join(lines) + "\n")


def generator_overrides(cfg) -> list[str]:
    """Hydra overrides that make ``data.generator`` equal to ``cfg`` (so a generated folder is reused)."""
    from dataclasses import asdict

    return [
        f"data.generator.{k}={list(v) if isinstance(v, tuple) else v}".replace(" ", "") for k, v in asdict(cfg).items()
    ]


# MVSNet's own readers, re-stated independently of mvsself.io: fixed line numbers, no validation.


def mvsnet_read_cam(path):
    """MVSNet's reader, re-stated: fixed line numbers, whitespace-separated floats."""
    lines = [line.rstrip() for line in open(path)]
    extrinsic = np.array(" ".join(lines[1:5]).split(), dtype=np.float32).reshape(4, 4)
    intrinsic = np.array(" ".join(lines[7:10]).split(), dtype=np.float32).reshape(3, 3)
    depth_min, depth_interval = (float(x) for x in lines[11].split()[:2])
    return extrinsic, intrinsic, depth_min, depth_interval


def mvsnet_read_pairs(path):
    with open(path) as f:
        n = int(f.readline())
        return {int(f.readline()): [int(x) for x in f.readline().split()[1::2]] for _ in range(n)}


def mvsnet_read_pfm(path):
    with open(path, "rb") as f:
        assert f.readline().decode().rstrip() == "Pf"
        width, height = map(int, re.match(r"^(\d+)\s(\d+)\s$", f.readline().decode()).groups())
        scale = float(f.readline().decode().rstrip())
        data = np.fromfile(f, ("<" if scale < 0 else ">") + "f")
    return np.flipud(data.reshape(height, width))


def tiny_datamodule(tiny_synthetic):
    """The tiny synthetic data as a DataModule: 2 sources, no training labels, test light only for testing."""
    from mvsself.data.datamodules import SyntheticDataModule

    root, generator = tiny_synthetic
    return SyntheticDataModule(
        str(root),
        generator,
        n_src_views={"train": 2, "val": 2, "test": 2},
        depth_source={"train": "none", "val": "gt", "test": "gt"},
        lights={"test": [generator.test_light]},
    )


def copy_as_test_layout(tiny_synthetic, dest: Path) -> Path:
    """The tiny synthetic training scan ``scan1`` rewritten in the MVSNet test layout under ``dest``,
    with all-object masks (light 0 only)."""
    import shutil

    from mvsself.data.layouts import DTUTrainingLayout
    from mvsself.io import read_pair_file, write_image, write_pair_file

    root, generator = tiny_synthetic
    layout = DTUTrainingLayout()
    pairs = read_pair_file(layout.path(root, "pairs", "scan1"))
    for folder in ("cams", "images", "masks"):
        (dest / "scan1" / folder).mkdir(parents=True, exist_ok=True)
    width, height = generator.image_size
    for v in pairs:
        shutil.copy(layout.path(root, "cams", "scan1", v), dest / f"scan1/cams/{v:08d}_cam.txt")
        shutil.copy(layout.path(root, "image", "scan1", v, 0), dest / f"scan1/images/{v:08d}.png")
        write_image(dest / f"scan1/masks/{v:08d}.png", np.ones((height, width), bool))
    write_pair_file(dest / "scan1/pair.txt", pairs)
    return dest


class OracleNet(nn.Module):
    """Returns the ground-truth depth of the reference view it recognises by its extrinsics."""

    n_levels = 2

    def __init__(self, scene, noise: float = 0.0):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(1))
        self.noise = noise
        self.views = [(torch.from_numpy(v.camera.cam_T_world).float(), read_pfm(v.depth)) for v in scene.views.values()]

    def forward(self, images, intrinsics, extrinsics, depth_min, depth_max, n_levels=None):
        H, W = images.shape[-2:]
        distances = [float((T - extrinsics[0, 0]).abs().sum()) for T, _ in self.views]
        depth = resize_depth(self.views[int(np.argmin(distances))][1], (W, H))
        depth = torch.from_numpy(depth)[None] + self.noise
        return CVPMVSNetOutput([depth], torch.ones_like(depth))
