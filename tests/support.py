"""Helpers shared by the test modules (imported as ``support``; ``conftest`` names clash across folders)."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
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
