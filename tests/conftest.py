from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from support import SHARED_DATA, tiny_generator


@pytest.fixture(scope="session")
def tiny_synthetic(tmp_path_factory) -> tuple[Path, object]:
    """(root, generator config) of a tiny synthetic dataset, generated once per session."""
    from mvsself.data.synthetic import generate_dataset

    cfg = tiny_generator()
    root = tmp_path_factory.mktemp("synthetic")
    made = os.environ.get("MVSSELF_TINY_SYNTHETIC")  # generated before (bench/gpu_check.sh: a box without Open3D)
    if made:
        shutil.copytree(made, root, dirs_exist_ok=True)
    generate_dataset(root, cfg, progress=False)  # nothing left to do when the copy is complete
    return root, cfg


@pytest.fixture
def scan24_root() -> Path:
    root = SHARED_DATA / "dtu_real"
    if not (root / "scan24" / "pair.txt").is_file():
        pytest.skip(f"real DTU scan 24 not found at {root}")
    return root
