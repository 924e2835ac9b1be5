"""Test-scan evaluation streams scan by scan (host memory of one scan's maps) and runs on the model's device."""

import weakref

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from torch import nn

from mvsself.eval import fusion
from mvsself.models.cvp_mvsnet import CVPMVSNetOutput
from mvsself.tasks import evaluate
from mvsself.tasks.building import build_datamodule

from support import CONF, generator_overrides, tiny_generator


class MidPlane(nn.Module):
    """The fronto-parallel plane halfway through each sample's depth range (no CNN: fast)."""

    n_levels = 2

    def __init__(self, device: str = "cpu") -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(1, device=device))

    def forward(self, images, intrinsics, extrinsics, depth_min, depth_max, n_levels=None):
        B, _, _, H, W = images.shape
        depth = ((depth_min + depth_max) / 2).view(B, 1, 1).expand(B, H, W).clone()
        return CVPMVSNetOutput([depth], torch.ones_like(depth))


@pytest.fixture(scope="module")
def three_test_scans(tmp_path_factory):
    from mvsself.data.synthetic import generate_dataset

    cfg = tiny_generator(test_scans=[2, 5, 6])
    root = tmp_path_factory.mktemp("three_test_scans")
    generate_dataset(root, cfg, progress=False)
    return root, cfg


def _setup(data, *overrides):
    root, generator = data
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", ["task=eval", f"data.root={root}", *generator_overrides(generator), *overrides])
    return cfg, build_datamodule(cfg)


def _peak_views_held(cfg, datamodule, every, scans, out_dir, monkeypatch):
    """Score the first ``scans`` of the test scans ``every``; the most ViewPredictions alive at once, and the
    scans' results."""
    alive, peak = [0], [0]

    def freed():
        alive[0] -= 1

    class Counted(fusion.ViewPrediction):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            alive[0] += 1
            peak[0] = max(peak[0], alive[0])
            weakref.finalize(self, freed)

    monkeypatch.setattr(fusion, "ViewPrediction", Counted)
    monkeypatch.setattr(datamodule, "scenes", lambda split: every[:scans] if split == "test" else [])
    results, sums = evaluate._score_my_scans(cfg, MidPlane(), datamodule, out_dir, "eval", {})
    return peak[0], results, sums


def test_evaluating_more_scans_holds_no_more_views_at_once(three_test_scans, tmp_path, monkeypatch):
    cfg, datamodule = _setup(three_test_scans, "eval.shift=false")  # the shift holds a shifted copy of a scan too
    n_views, every = three_test_scans[1].n_views, datamodule.scenes("test")
    one, results_one, _ = _peak_views_held(cfg, datamodule, every, 1, tmp_path / "one", monkeypatch)
    three, results_three, sums = _peak_views_held(cfg, datamodule, every, 3, tmp_path / "three", monkeypatch)
    assert [r.scene for r in results_three] == ["scan2", "scan5", "scan6"]
    assert int(sums["count"]) > 0  # every view's depth errors were added before its scan was freed
    assert one == three == n_views  # one scan's views at a time (the old code held 3 x 8 = 24)
    assert results_one[0] == results_three[0]  # scan2 scores the same alone
    assert (tmp_path / "three" / "scan6.ply").is_file()


def test_fusion_and_the_gt_free_measures_run_on_the_models_device(three_test_scans, tmp_path, monkeypatch):
    """A model on the ``meta`` device (none of the code's defaults): every device argument must be its."""
    cfg, datamodule = _setup(three_test_scans, "eval.shift=false")  # the shift's search needs values
    every = datamodule.scenes("test")
    monkeypatch.setattr(datamodule, "scenes", lambda split: every[:1] if split == "test" else [])
    predictions = fusion.predict_depths(MidPlane(), datamodule.dataset("test"), 2, progress=False)
    monkeypatch.setattr(evaluate, "predict_depths", lambda *args, **kwargs: predictions)
    devices: dict[str, list] = {}

    def spy(name, fn):
        def called(*args, device="cpu", **kwargs):
            devices.setdefault(name, []).append(device)
            return fn(*args, device="cpu", **kwargs)  # computed on the CPU here, as meta holds no values

        return called

    fuse_scene = fusion.ConsistencyFilter.fuse_scene
    monkeypatch.setattr(
        fusion.ConsistencyFilter,
        "fuse_scene",
        lambda self, maps, pairs, device="cpu", views=None: spy("fuse", fuse_scene)(self, maps, pairs, device=device),
    )
    monkeypatch.setattr(evaluate, "scene_photometric_errors", spy("photo", evaluate.scene_photometric_errors))
    monkeypatch.setattr(evaluate, "mask_agreement", spy("masks", evaluate.mask_agreement))
    monkeypatch.setattr(
        evaluate, "scene_masks", lambda scene, views: {v: np.ones_like(p.depth, bool) for v, p in views.items()}
    )
    net = MidPlane(device="meta")
    results, _ = evaluate._score_my_scans(cfg, net, datamodule, tmp_path, "eval", {})
    assert devices == {name: [torch.device("meta")] for name in ("fuse", "photo", "masks")}
    assert 0 <= results[0].gt_free["mask_inside"] <= 1


def test_the_ground_truth_cache_keeps_what_fits_its_budget(monkeypatch):
    from mvsself.eval.dtu import DTUGroundTruth
    from mvsself.io.dtu_gt import ObsMask
    from mvsself.types import EvalGroundTruth

    loads = []

    def load(eval_gt):  # 1 MiB of points (3 MiB with their tree), a 1 KiB mask
        loads.append(eval_gt.points.name)
        return DTUGroundTruth(np.zeros((2**17 // 3, 3)), ObsMask(np.zeros(1024, bool), np.zeros((2, 3)), 1.0), None)

    monkeypatch.setattr(evaluate, "load_dtu_ground_truth", load)
    cache: dict = {}
    scans = [EvalGroundTruth(points=__import__("pathlib").Path(f"stl{n}.ply")) for n in range(4)]
    for _ in range(2):  # two evaluations of the same four scans, as the pipeline's stages
        for gt in scans:
            evaluate.cached_dtu_ground_truth(gt, cache, max_gib=7 / 1024)  # two scans fit
    assert len(cache) == 2 and loads == ["stl0.ply", "stl1.ply", "stl2.ply", "stl3.ply", "stl2.ply", "stl3.ply"]
    evaluate.cached_dtu_ground_truth(scans[3], {}, None)  # no limit
    assert evaluate.ground_truth_bytes(load(scans[0])) == 3 * (2**17 // 3) * 3 * 8 + 1024
