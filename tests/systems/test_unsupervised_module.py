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


def test_a_training_step_syncs_with_the_host_once_to_check_the_loss(tiny_synthetic, monkeypatch):
    root, _ = tiny_synthetic
    module = UnsupervisedMVSModule(
        CVPMVSNet(n_levels=2, n_planes=8), SynthesisLoss(WEIGHTS), optimizer=lambda params: torch.optim.Adam(params)
    )
    checks = []
    isfinite = torch.isfinite
    monkeypatch.setattr(torch, "isfinite", lambda t: checks.append(t.shape) or isfinite(t))
    loss = module.training_step(_batch(root), 0)
    assert checks == [torch.Size([])] and torch.isfinite(loss)


def test_under_bf16_mixed_autocast_only_the_convolutions_run_in_bf16(tiny_synthetic):
    """What Lightning's trainer.precision=bf16-mixed runs (the training step inside torch.autocast, backward
    outside) equals model.conv_autocast=bfloat16 bit for bit: the geometry, the variance, the softmax and the
    loss stay in float32 (on a GPU autocast's op lists differ, so only close there)."""
    root, _ = tiny_synthetic
    batch = _batch(root)
    results = []
    for conv_autocast, enclosing in (("bfloat16", False), (None, True)):
        torch.manual_seed(0)
        module = UnsupervisedMVSModule(
            CVPMVSNet(n_levels=2, n_planes=8, conv_autocast=conv_autocast),
            SynthesisLoss(WEIGHTS),
            optimizer=lambda params: torch.optim.Adam(params),
        )
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=enclosing):
            loss = module.training_step(batch, 0)
        loss.backward()
        results.append((loss.detach(), [p.grad for p in module.net.parameters()]))
    (loss_a, grads_a), (loss_b, grads_b) = results
    assert loss_b.dtype == torch.float32 and torch.equal(loss_a, loss_b)
    assert all(torch.equal(a, b) for a, b in zip(grads_a, grads_b, strict=True))


def test_a_training_step_runs_with_deterministic_algorithms_on_cpu(tiny_synthetic):
    """What trainer.deterministic=true sets on CPU: no op of the step (best-k selection included) refuses."""
    root, _ = tiny_synthetic
    torch.manual_seed(0)
    module = UnsupervisedMVSModule(
        CVPMVSNet(n_levels=2, n_planes=8),
        SynthesisLoss(WEIGHTS, best_k=1),
        optimizer=lambda params: torch.optim.Adam(params),
    )
    torch.use_deterministic_algorithms(True)
    try:
        loss = module.training_step(_batch(root), 0)
        loss.backward()
    finally:
        torch.use_deterministic_algorithms(False)
    assert torch.isfinite(loss)
