"""Helpers shared by the test modules (imported as ``support``; ``conftest`` names clash across folders)."""

from __future__ import annotations

import os
from pathlib import Path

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
