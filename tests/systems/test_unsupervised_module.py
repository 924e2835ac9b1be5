import torch

from mvsself.data import MVSDataset, parse_dtu_training_scan
from mvsself.losses import SynthesisLoss
from mvsself.models import CVPMVSNet
from mvsself.systems import UnsupervisedMVSModule

WEIGHTS = {"gradient": 1.0, "ssim": 1.0, "perceptual": 0.0, "smoothness": 0.1}


def _batch(root):
    scene = parse_dtu_training_scan(root, 1, lights=[0])
    sample = MVSDataset([scene], n_src_views=2, lights=[0])[0]
    return {k: v.unsqueeze(0) if torch.is_tensor(v) else [v] for k, v in sample.items()}


def test_gradients_reach_every_parameter(tiny_synthetic):
    root, _ = tiny_synthetic
    torch.manual_seed(0)
    module = UnsupervisedMVSModule(
        CVPMVSNet(n_levels=2, n_planes=16), SynthesisLoss(WEIGHTS), optimizer=lambda params: torch.optim.Adam(params)
    )
    loss = module.training_step(_batch(root), 0)
    assert torch.isfinite(loss) and loss > 0
    loss.backward()
    missing = [name for name, p in module.net.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, missing


def test_depth_warping_variant_trains_too(tiny_synthetic):
    root, _ = tiny_synthetic
    module = UnsupervisedMVSModule(
        CVPMVSNet(n_levels=2, n_planes=16),
        SynthesisLoss(WEIGHTS, synthesis="depth"),
        optimizer=lambda params: torch.optim.Adam(params),
    )
    loss = module.training_step(_batch(root), 0)
    loss.backward()
    assert module.net.featurePyramid.conv0aa[0].weight.grad.abs().sum() > 0
