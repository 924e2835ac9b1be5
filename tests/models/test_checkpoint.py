"""Reference checkpoints and our own load strictly and reproduce the outputs."""

from __future__ import annotations

import pytest
import torch

from mvsself.models import CVPMVSNet, extract_state_dict, load_reference_checkpoint, strip_prefix


@pytest.fixture
def trained(batch_factory):
    torch.manual_seed(0)
    model = CVPMVSNet(n_planes=8, inference_batch_norm="running")  # outputs that depend on the buffers
    for bn in model.modules():  # non-default buffers, so that they must round-trip too
        if isinstance(bn, torch.nn.BatchNorm3d):
            bn.running_mean.uniform_(-0.1, 0.1)
            bn.running_var.uniform_(0.5, 2.0)
            bn.num_batches_tracked.fill_(7)
    model.eval()
    batch = batch_factory(H=32, W=48)
    with torch.no_grad():
        out = model(**batch, n_levels=2)
    return model, batch, out


def _same_outputs(model, batch, expected):
    model.inference_batch_norm = "running"
    with torch.no_grad():
        out = model.eval()(**batch, n_levels=2)
    torch.testing.assert_close(out.depth, expected.depth, rtol=0, atol=0)
    torch.testing.assert_close(out.confidence, expected.confidence, rtol=0, atol=0)


def test_reference_format_round_trip(tmp_path, trained):
    model, batch, expected = trained
    path = tmp_path / "model_000027.ckpt"
    torch.save({"epoch": 27, "model": model.state_dict(), "optimizer": {"state": {}, "param_groups": []}}, path)
    loaded = load_reference_checkpoint(path, n_planes=8)
    assert isinstance(loaded, CVPMVSNet)
    _same_outputs(loaded, batch, expected)


@pytest.mark.parametrize("wrap", ["bare", "dataparallel", "lightning"])
def test_other_checkpoint_layouts_load(tmp_path, trained, wrap):
    model, batch, expected = trained
    sd = model.state_dict()
    if wrap == "bare":
        obj = sd
    elif wrap == "dataparallel":
        obj = {"model": {f"module.{k}": v for k, v in sd.items()}}
    else:  # a LightningModule holding the net as `net` next to other weights (a loss network)
        obj = {
            "epoch": 3,
            "global_step": 10,
            "state_dict": {**{f"net.{k}": v for k, v in sd.items()}, "loss.vgg.0.weight": torch.zeros(2)},
            "hyper_parameters": {"lr": 1e-3, "n_levels": 2},
        }
    path = tmp_path / "ckpt.pt"
    torch.save(obj, path)
    _same_outputs(load_reference_checkpoint(path, n_planes=8), batch, expected)


def test_explicit_prefix_and_errors(trained):
    model = trained[0]
    sd = {f"net.{k}": v for k, v in model.state_dict().items()}
    assert list(extract_state_dict({"state_dict": sd}, prefix="net.")) == list(model.state_dict())
    with pytest.raises(KeyError):
        strip_prefix(sd, "model.")
    with pytest.raises(KeyError):
        extract_state_dict({"state_dict": {"x": torch.zeros(1)}})


def test_loading_is_strict(tmp_path, trained):
    sd = dict(trained[0].state_dict())
    del sd["cost_reg_refine.prob0.bias"]
    path = tmp_path / "broken.ckpt"
    torch.save({"model": sd}, path)
    with pytest.raises(RuntimeError, match=r"prob0\.bias"):
        load_reference_checkpoint(path)


def test_load_weights_errors_name_the_file_and_what_it_is_not(tmp_path, trained):
    from mvsself.io.errors import MVSFormatError
    from mvsself.models import load_weights

    missing = tmp_path / "nope.ckpt"
    with pytest.raises(FileNotFoundError, match=r"nope\.ckpt: no such file"):
        load_weights(CVPMVSNet(), missing)
    garbage = tmp_path / "x.ckpt"
    garbage.write_text("not a checkpoint\n")
    with pytest.raises(MVSFormatError, match=r"x\.ckpt: not a PyTorch checkpoint") as error:
        load_weights(CVPMVSNet(), garbage)
    assert "weights_only" not in str(error.value) and "\n" not in str(error.value)
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {"encoder.weight": torch.zeros(2)}}, other)
    with pytest.raises(MVSFormatError, match=r"other\.ckpt: not a CVP-MVSNet checkpoint"):
        load_weights(CVPMVSNet(), other)
    wide = tmp_path / "wide.ckpt"
    torch.save(CVPMVSNet(regularizer_channels=(8, 16, 32)).state_dict(), wide)
    with pytest.raises(MVSFormatError, match=r"wide\.ckpt: weights of another architecture"):
        load_weights(CVPMVSNet(), wide)
    model, batch, out = trained
    good = tmp_path / "good.ckpt"
    torch.save({"state_dict": {f"net.{k}": v for k, v in model.state_dict().items()}}, good)
    _same_outputs(load_weights(CVPMVSNet(n_planes=8), good), batch, out)


def test_plain_weights_are_pt_and_the_old_ckpt_name_still_loads_with_a_deprecation(tmp_path):
    from mvsself.models.checkpoint import weights_path

    new = tmp_path / "iter1.pt"
    assert weights_path(new) == new  # neither exists: the new name, to be written
    (tmp_path / "iter1.ckpt").write_bytes(b"old")
    with pytest.warns(DeprecationWarning, match=r"iter1\.ckpt: plain weights are now named \.pt"):
        assert weights_path(new) == tmp_path / "iter1.ckpt"
    new.write_bytes(b"new")
    assert weights_path(new) == new  # both: the new one wins
    assert weights_path(tmp_path / "self-last.ckpt") == tmp_path / "self-last.ckpt"  # Lightning's: as given
