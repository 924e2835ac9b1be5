"""Bad situations get a clear error or a safe recovery: busy or unwritable run folders, non-finite losses,
object masks that do not fit their images."""

import pickle

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from mvsself.data.layouts import parse_test_layout_scene
from mvsself.eval.fusion import ViewPrediction
from mvsself.io import LockBusyError, MVSFormatError, exclusive_lock, write_image
from mvsself.models import CVPMVSNet
from mvsself.systems import PseudoSupervisedMVSModule
from mvsself.tasks import run_task
from mvsself.tasks.evaluate import scene_masks

from support import CONF, copy_as_test_layout


def _cfg(*overrides):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", ["task=summary", *overrides])


def test_a_second_run_into_a_busy_folder_stops_before_writing(tmp_path):
    with exclusive_lock(tmp_path / ".mvsself.lock", "writing"):
        with pytest.raises(RuntimeError, match=r"another process \(pid \d+\) is writing to"):
            run_task(_cfg(), run_dir=tmp_path)
    assert not (tmp_path / "metrics.json").exists() and not (tmp_path / "config.yaml").exists()
    with pytest.raises(ValueError, match=r"summary\.dir"):  # the lock is free again
        run_task(_cfg(), run_dir=tmp_path)


def test_a_job_waits_for_the_data_another_job_is_generating_and_gives_up_after_the_deadline(
    tmp_path, monkeypatch, caplog
):
    from mvsself.tasks import launching

    class Generating:  # another job holds the data folder's lock for two more tries, then the data is there
        tries = 0

        def prepare_data(self):
            self.tries += 1
            if self.tries <= 2:
                raise LockBusyError("pid 1", f"generating synthetic data in {tmp_path}")
            return {"time/generate_s": 0.0}

    monkeypatch.setattr(launching.time, "sleep", lambda s: None)
    with caplog.at_level("INFO", logger="mvsself.tasks.launching"):
        data = launching.prepare_data(None, metrics := {}, Generating())
    assert data.tries == 3 and metrics == {"time/generate_s": 0.0}
    assert caplog.text.count(f"another process (pid 1) is generating synthetic data in {tmp_path}: waiting for it") == 1
    monkeypatch.setattr(launching, "DATA_WAIT_S", -1.0)
    with pytest.raises(RuntimeError, match=r"another process \(pid 1\) is generating .*; wait for it"):
        launching.prepare_data(None, {}, Generating())
    busy = pickle.loads(pickle.dumps(LockBusyError("pid 1", "writing")))  # as a launcher hands it back
    assert (busy.holder, busy.what, str(busy)) == ("pid 1", "writing", str(LockBusyError("pid 1", "writing")))


def test_an_unwritable_output_folder_is_named(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(OSError, match=r"a_file/run: cannot write to this folder \(Not a directory\)"):
        run_task(_cfg(), run_dir=blocker / "run")


def _batch():
    return {"scene": ["scan1"], "view_ids": torch.tensor([[3, 1, 2]])}


def test_non_finite_loss_raises_naming_the_batch_or_is_skipped():
    net = CVPMVSNet(n_planes=8)
    module = PseudoSupervisedMVSModule(net, optimizer=torch.optim.Adam)
    with pytest.raises(FloatingPointError, match=r"scene \['scan1'\], views \[\[3, 1, 2\]\].*on_nonfinite_loss=skip"):
        module.checked_total({"total": torch.tensor(float("nan"))}, _batch())
    skipping = PseudoSupervisedMVSModule(net, optimizer=torch.optim.Adam, on_nonfinite="skip")
    assert skipping.checked_total({"total": torch.tensor(float("inf"))}, _batch()) is None
    assert skipping.checked_total({"total": torch.tensor(1.5)}, _batch()) == 1.5
    with pytest.raises(ValueError, match="on_nonfinite"):
        PseudoSupervisedMVSModule(net, optimizer=torch.optim.Adam, on_nonfinite="ignore")


def test_object_masks_are_checked_against_their_images(tiny_synthetic, tmp_path):
    root = copy_as_test_layout(tiny_synthetic, tmp_path / "test_layout")
    scene = parse_test_layout_scene(root, "scan1")
    views = {
        v: ViewPrediction(np.ones((24, 32), np.float32), np.ones((24, 32)), np.eye(3), np.eye(4), np.zeros((24, 32, 3)))
        for v in (0, 1)
    }
    masks = scene_masks(scene, views)
    assert masks[0].shape == (24, 32) and masks[0].all()  # resized to the predictions
    bad = root / "scan1/masks/00000001.png"
    left_half = np.zeros((96, 128), bool)
    left_half[:, :64] = True
    write_image(bad, left_half)  # twice the image's size, same aspect ratio: area-resized
    assert (scene_masks(scene, views)[1] == np.repeat([[True] * 16 + [False] * 16], 24, axis=0)).all()
    write_image(bad, np.ones((40, 40), bool))  # square, for a 4:3 image
    with pytest.raises(MVSFormatError, match="mask is 40x40, which is not the aspect ratio of its 64x48") as info:
        scene_masks(scene, views)
    assert str(bad) in str(info.value)
    bad.unlink()
    assert scene_masks(parse_test_layout_scene(root, "scan1"), views) is None  # mask measures are skipped
