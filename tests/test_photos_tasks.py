"""task=sfm and task=import_colmap check every input before any work: each bad one stops the task at once with
its named error, and nothing is written outside the run folder (tests/photos/test_sfm.py runs them to the end)."""

import json
import time
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from PIL import Image

from mvsself.io import MVSFormatError
from mvsself.tasks import run_task
from mvsself.tasks.photos import check_sfm, scene_name
from mvsself.tasks.preflight import InputError
from mvsself.tasks.runner import task_function

from support import CONF


def _photos(folder: Path, n: int, size=(40, 30)) -> Path:
    folder.mkdir(parents=True)
    rng = np.random.default_rng(n)
    for i in range(n):
        Image.fromarray(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)).save(folder / f"p{i}.png")
    return folder


def _cfg(*overrides: str):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", list(overrides))


def _bad_folder(tmp_path: Path, kind: str) -> Path:
    if kind == "missing":
        return tmp_path / "nowhere"
    if kind == "two":
        return _photos(tmp_path / "two", 2)
    folder = _photos(tmp_path / "photos", 3)
    if kind == "undecodable":
        (folder / "broken.jpg").write_bytes(b"\xff\xd8 not really a JPEG")
    elif kind == "sizes":
        Image.new("RGB", (64, 48)).save(folder / "other.png")
    return folder


CASES = {
    "missing": (FileNotFoundError, r"nowhere: the folder of photographs does not exist \(photos.images\)"),
    "two": (InputError, r"holds 2 photographs: p0.png, p1.png .* needs at least 3"),
    "undecodable": (InputError, r"1 photographs do not decode: broken.jpg"),
    "sizes": (InputError, r"photos.image_size: the photographs have sizes \[\(40, 30\), \(64, 48\)\]"),
    "matcher": (InputError, r"photos.matcher must be one of \('auto', 'exhaustive', 'sequential'\)"),
    "occupied": (FileExistsError, r"scene exists and holds other files \(cams\).*photos.overwrite=true"),
}


@pytest.mark.parametrize("kind", sorted(CASES))
def test_a_bad_input_stops_task_sfm_before_any_work_naming_it(kind, tmp_path):
    folder = _bad_folder(tmp_path, kind)
    out = tmp_path / "out"
    overrides = ["task=sfm", f"photos.images={folder}", f"photos.out={out}", "photos.scene=scene"]
    if kind == "matcher":
        overrides.append("photos.matcher=vocab_tree")
    if kind == "occupied":
        (out / "scene" / "cams").mkdir(parents=True)
    before = sorted(p for p in tmp_path.rglob("*"))
    task_function("sfm")  # the task's module imported: the time below is the checks'
    error, message = CASES[kind]
    start = time.perf_counter()
    with pytest.raises(error, match=message):
        run_task(_cfg(*overrides), tmp_path / "run")
    assert time.perf_counter() - start < 2.0
    assert sorted(p for p in tmp_path.rglob("*") if "run" not in p.relative_to(tmp_path).parts) == before
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["error"].startswith(error.__name__)


def test_the_checks_of_a_folder_take_well_under_a_second(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(49):  # decoded whole, as photographs of DTU's size
        Image.new("RGB", (640, 480), (i, 2 * i, 3 * i)).save(folder / f"{i:03d}.png")
    cfg = _cfg("task=sfm", f"photos.images={folder}", f"photos.out={tmp_path / 'out'}")
    check_sfm(cfg)  # imports once
    start = time.perf_counter()
    plan = check_sfm(cfg)
    assert time.perf_counter() - start < 1.0
    assert len(plan.photos.names) == 49 and plan.work_dir == tmp_path / "out" / "photos" / "sfm"
    assert not (tmp_path / "out").exists()


def test_the_scene_is_named_after_the_folder_or_its_parent_when_it_is_called_images():
    def cfg(images, scene=None):
        return OmegaConf.create({"photos": {"images": images, "scene": scene}})

    assert scene_name(cfg("/data/scan24/images")) == "scan24"
    assert scene_name(cfg("/data/garden")) == "garden"
    assert scene_name(cfg("/data/garden", "mine")) == "mine"


@pytest.mark.parametrize(
    "overrides, error, message",
    [
        ([], InputError, r"photos.model: task=import_colmap reads a COLMAP sparse model folder"),
        (["photos.model={tmp}/none"], FileNotFoundError, r"photos.model .*/none: no such folder"),
        (["photos.model={tmp}", "photos.images={tmp}/none"], FileNotFoundError, r"photos.images .*/none: no such"),
        (["photos.model={tmp}", "photos.images={tmp}"], MVSFormatError, r"no COLMAP model here"),
    ],
)
def test_a_bad_input_stops_task_import_colmap_naming_it(overrides, error, message, tmp_path):
    overrides = [o.format(tmp=tmp_path) for o in overrides]
    cfg = _cfg("task=import_colmap", f"photos.out={tmp_path / 'out'}", *overrides)
    with pytest.raises(error, match=message):
        run_task(cfg, tmp_path / "run")
    assert not (tmp_path / "out").exists()


def test_the_next_command_keeps_the_photographs_aspect_at_a_training_size_of_160(caplog):
    from mvsself.tasks.photos import _log_next_command

    with caplog.at_level("INFO", logger="mvsself.tasks.photos"):
        _log_next_command(Path("/data/photos"), "garden", (1920, 1080))
        _log_next_command(Path("/data/photos"), "scan24", (640, 480))
    assert caplog.messages == [
        "next, train on it: python run.py experiment=photos_cpu photos.out=/data/photos photos.scene=garden "
        "data.image_size=[160,88]",
        "next, train on it: python run.py experiment=photos_cpu photos.out=/data/photos photos.scene=scan24",
    ]
