"""Self-training's loss: the labels' L1, and with ``synthesis_weight`` the unsupervised loss beside it on the
pixels without a label (or on all)."""

import numpy as np
import pytest
import torch

from mvsself.data import MVSDataset, parse_dtu_training_scan
from mvsself.losses import PseudoDepthLoss, SynthesisLoss
from mvsself.losses.pseudo import label_at
from mvsself.models import CVPMVSNet
from mvsself.systems import PseudoSupervisedMVSModule

WEIGHTS = {"gradient": 1.0, "ssim": 1.0, "perceptual": 0.0, "smoothness": 0.1}


def _batch(root):
    scene = parse_dtu_training_scan(root, 1, lights=[0])
    sample = MVSDataset([scene], n_src_views=2, lights=[0], depth_source="gt")[0]
    return {k: v.unsqueeze(0) if torch.is_tensor(v) else [v] for k, v in sample.items()}


def _module(**kwargs):
    torch.manual_seed(0)
    return PseudoSupervisedMVSModule(
        CVPMVSNet(n_levels=2, n_planes=8), optimizer=lambda params: torch.optim.Adam(params), **kwargs
    )


class Spy(SynthesisLoss):
    def forward(self, output, extrinsics, pixels=None):
        self.pixels = pixels
        return super().forward(output, extrinsics, pixels)


def test_without_a_weight_the_synthesis_loss_is_not_built_and_the_loss_is_the_labels(tiny_synthetic):
    root, _ = tiny_synthetic
    batch = _batch(root)
    # a perceptual term without its weights file would fail if it were built
    node = {"_target_": "mvsself.losses.SynthesisLoss", "weights": {**WEIGHTS, "perceptual": 1.0}}
    module = _module(synthesis=node, synthesis_weight=0.0)
    assert module.synthesis is None and "synthesis" not in module.hparams
    out = module(batch)
    assert torch.equal(module.training_step(batch, 0), PseudoDepthLoss()(out.depths, batch["depth"])["total"])


@pytest.mark.parametrize("unit", ["scene", "interval"])
def test_on_every_pixel_the_total_is_the_labels_plus_the_weighted_synthesis(tiny_synthetic, unit):
    root, _ = tiny_synthetic
    batch = _batch(root)
    scene = parse_dtu_training_scan(root, 1, lights=[0])
    interval = float(np.median([view.camera.depth_interval for view in scene.views.values()]))
    assert batch["scene_interval"].tolist() == [pytest.approx(interval)]  # the median of its cam files' steps
    module = _module(
        synthesis=SynthesisLoss(WEIGHTS), synthesis_weight=0.25, synthesis_where="all", synthesis_unit=unit
    )
    out = module(batch)
    scale = interval if unit == "interval" else 1.0
    expected = (
        PseudoDepthLoss()(out.depths, batch["depth"])["total"]
        + 0.25 * scale * SynthesisLoss(WEIGHTS)(out, batch["extrinsics"])["total"]
    )
    assert torch.allclose(module.training_step(batch, 0), expected, rtol=1e-6)


def test_a_weight_in_intervals_balances_the_terms_alike_in_a_scene_1000_times_larger(tiny_synthetic):
    root, _ = tiny_synthetic
    batch = _batch(root)
    module = _module(
        synthesis=SynthesisLoss(WEIGHTS), synthesis_weight=0.25, synthesis_where="all", synthesis_unit="interval"
    )
    out = module(batch)
    larger = {**batch, "scene_interval": 1000 * batch["scene_interval"]}
    # the labels' L1 of a scene 1000 times larger is 1000 times larger; so is the synthesis term's weight
    assert float(module.synthesis_scale(larger)) == pytest.approx(1000 * float(module.synthesis_scale(batch)), rel=1e-6)
    assert float(module.synthesis_scale(batch)) == pytest.approx(batch["scene_interval"].item())
    batch["scene_interval"] = torch.full_like(batch["scene_interval"], float("nan"))  # cam files without one
    with pytest.raises(ValueError, match=r"needs positive depth intervals .*pseudo.synthesis.unit=scene"):
        module.synthesis_scale(batch)
    del batch["scene_interval"]
    with pytest.raises(ValueError, match="needs the batch's scene_interval"):
        module.with_synthesis(module.loss(out.depths, batch["depth"]), out, batch)


def test_on_unlabelled_pixels_it_counts_each_level_s_pixels_without_a_label(tiny_synthetic):
    root, _ = tiny_synthetic
    batch = _batch(root)
    label = batch["depth"].clone()
    label[..., : label.shape[-1] // 2] = 0  # the left half has no label
    batch["depth"] = label
    spy = Spy(WEIGHTS)
    module = _module(synthesis=spy, synthesis_weight=1.0)
    loss = module.training_step(batch, 0)
    out = module(batch)
    assert len(spy.pixels) == len(out.depths) == 2
    for depth, pixels in zip(out.depths, spy.pixels, strict=True):
        assert torch.equal(pixels, label_at(label, depth.shape[-2:]) == 0)
        assert pixels[..., : depth.shape[-1] // 2].all()
    loss.backward()  # the unlabelled half's synthesis reaches the network
    assert module.net.featurePyramid.conv0aa[0].weight.grad.abs().sum() > 0


def test_fully_labelled_views_leave_the_synthesis_term_nothing(tiny_synthetic):
    root, _ = tiny_synthetic
    batch = _batch(root)
    batch["depth"] = torch.full_like(batch["depth"], 500.0)  # every pixel labelled, so none for synthesis
    module = _module(synthesis=SynthesisLoss(WEIGHTS), synthesis_weight=1.0)
    out = module(batch)
    terms = module.with_synthesis(module.loss(out.depths, batch["depth"]), out, batch)
    assert terms["synthesis/valid_fraction"] == 0
    assert terms["synthesis/gradient"] == 0 and terms["synthesis/ssim"] == 0 and terms["synthesis/smoothness"] == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"synthesis_weight": -1.0}, "synthesis_weight must be >= 0"),
        ({"synthesis_weight": 1.0, "synthesis_where": "labelled"}, "synthesis_where must be one of"),
        ({"synthesis_weight": 1.0}, "needs a synthesis loss"),
        ({"synthesis_weight": 1.0, "synthesis_unit": "metre"}, "synthesis_unit must be one of"),
    ],
)
def test_bad_synthesis_settings_fail_naming_them(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _module(**kwargs)


def test_a_bad_synthesis_setting_in_the_config_stops_a_task_before_any_work():
    from hydra import compose, initialize_config_module

    from mvsself.tasks.inputs import check_inputs

    with initialize_config_module("mvsself.conf", version_base="1.3"):
        cfg = compose("config", overrides=["paths.output_dir=/tmp/unused", "pseudo.synthesis.where=labelled"])
    with pytest.raises(ValueError, match=r"pseudo.synthesis: synthesis_where must be one of .*got 'labelled'"):
        check_inputs(cfg, pseudo_labels=True)
