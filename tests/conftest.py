from __future__ import annotations

import os
from pathlib import Path

import pytest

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


@pytest.fixture(scope="session")
def tiny_synthetic(tmp_path_factory) -> tuple[Path, object]:
    """(root, generator config) of a tiny synthetic dataset, generated once per session."""
    from mvsself.data.synthetic import generate_dataset

    cfg = tiny_generator()
    root = tmp_path_factory.mktemp("synthetic")
    generate_dataset(root, cfg, progress=False)
    return root, cfg


@pytest.fixture
def scan24_root() -> Path:
    root = SHARED_DATA / "dtu_real"
    if not (root / "scan24" / "pair.txt").is_file():
        pytest.skip(f"real DTU scan 24 not found at {root}")
    return root
