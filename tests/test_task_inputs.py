"""Every task that names a checkpoint checks it (and its other inputs) before it generates data, trains or
writes anything: a bad one stops the task at once, naming the file."""

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

import mvsself
from mvsself.io import MVSFormatError
from mvsself.models import CVPMVSNet
from mvsself.tasks import run_task
from mvsself.tasks.runner import task_function

from support import CONF

TASKS_WITH_A_CHECKPOINT = ("train_unsup", "train_sup", "self_train", "pseudo", "eval", "pipeline", "control")
# what each bad checkpoint's message says
BAD = {"junk": "not a PyTorch checkpoint of plain tensors", "other_shape": "weights of another architecture"}


@pytest.fixture(scope="module")
def bad_checkpoints(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("checkpoints")
    junk = folder / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint" * 64)
    other_shape = folder / "narrow.pt"  # a CVP-MVSNet of other feature widths than the configured one
    torch.save({"state_dict": CVPMVSNet(feature_channels=[8] * 9).state_dict()}, other_shape)
    return {"junk": junk, "other_shape": other_shape}


@pytest.mark.parametrize("kind", sorted(BAD))
@pytest.mark.parametrize("task", TASKS_WITH_A_CHECKPOINT)
def test_a_bad_checkpoint_stops_the_task_before_any_work(task, kind, bad_checkpoints, tmp_path):
    ckpt = bad_checkpoints[kind]
    data = tmp_path / "data"  # not generated yet: the task would generate the synthetic data here first
    overrides = [f"task={task}", f"ckpt={ckpt}", f"data.root={data}", "data.depth_source.train=gt"]
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides)
    run_dir = tmp_path / "run"
    task_function(task)  # the task's module imported: the time below is the check's, not the import's
    start = time.perf_counter()
    with pytest.raises(MVSFormatError, match=re.escape(str(ckpt)) + ".*" + BAD[kind]):
        run_task(cfg, run_dir)
    assert time.perf_counter() - start < 2.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no data, nothing beside the run folder
    # the run folder holds what every run leaves: its config, and metrics.json with the error
    assert sorted(p.name for p in run_dir.iterdir()) == [".mvsself.lock", "config.yaml", "metrics.json"]
    assert str(ckpt) in (run_dir / "metrics.json").read_text()


def test_the_command_line_names_a_bad_checkpoint_and_exits_2_leaving_the_folder_as_it_was(bad_checkpoints, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "MVSSELF_ROOT"}  # the installed command: this folder
    env["PYTHONPATH"] = os.pathsep.join([str(Path(mvsself.__file__).parents[1]), env.get("PYTHONPATH", "")])
    ckpt = bad_checkpoints["junk"]
    done = subprocess.run(
        [sys.executable, "-m", "mvsself", "task=eval", f"ckpt={ckpt}", "hydra.run.dir=run"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2, done.stderr[-3000:]
    said = done.stdout + done.stderr
    assert f"{ckpt}: {BAD['junk']}" in said and "Traceback" not in said
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # Hydra's run folder only: no data/
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [
        ".hydra",
        ".mvsself.lock",
        "config.yaml",
        "metrics.json",
        "mvsself.log",
    ]


@pytest.mark.parametrize("task", ["eval", "pseudo"])
def test_a_missing_checkpoint_is_named_before_any_work(task, tmp_path):
    missing = tmp_path / "nowhere.pt"
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", [f"task={task}", f"ckpt={missing}", f"data.root={tmp_path / 'data'}"])
    with pytest.raises(FileNotFoundError, match=re.escape(f"checkpoint {missing}: no such file")):
        run_task(cfg, tmp_path / "run")
    assert not (tmp_path / "data").exists()


@pytest.mark.parametrize(
    ("overrides", "error"),
    [
        (["eval.shift=maybe"], "eval.shift must be true or false, got 'maybe'"),
        (["eval.shift_search.window=4"], "window"),
        (["eval.shift_search.image_set=train"], "image_set='train' is not used"),
    ],
)
def test_a_bad_test_time_shift_is_named_before_any_work(overrides, error, tmp_path):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", ["task=eval", "ckpt=unused.pt", "eval.shift=true", *overrides])
    with pytest.raises(Exception, match=error):
        run_task(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "eval").exists()


@pytest.mark.parametrize(
    ("overrides", "error"),
    [
        (["eval.unseen.texture_photos=[nope.jpg]"], r"eval\.unseen\.texture_photos: texture photograph nope\.jpg"),
        (["eval.unseen.supersample=0"], r"eval\.unseen: .*supersample must be >= 1"),
    ],
)
def test_a_bad_unseen_scene_is_named_before_any_work(overrides, error, tmp_path):
    """The unseen scene is generated after the training: its values are checked before it."""
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", ["task=pipeline", f"data.root={tmp_path / 'data'}", *overrides])
    with pytest.raises((FileNotFoundError, ValueError), match=error):
        run_task(cfg, tmp_path / "run")
    assert not (tmp_path / "data").exists() and not (tmp_path / "run" / "checkpoints").exists()


@pytest.mark.parametrize("part", ["shift", "check"])
def test_a_labels_shift_or_check_on_images_the_data_lacks_is_named_before_any_work(part, scan24_root, tmp_path):
    overrides = ["experiment=scan24_cpu", f"paths.shared_dir={scan24_root.parent.parent}", f"pseudo/{part}=photometric"]
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", [*overrides, f"pseudo.{part}.image_set=hr"])  # the photographs have no second set
        inferred_from = compose("config", overrides).pseudo.callback.labeler[part].image_set
    assert inferred_from == "train"  # the preset's labels are inferred from the photographs themselves
    with pytest.raises(FileNotFoundError, match=rf"pseudo.{part}.image_set='hr': scan24 view 0 has no high-resolution"):
        run_task(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "checkpoints").exists()
