"""Running the network for inference: eval mode, no autograd, the autocast choice, state restored."""

import pytest
import torch

from mvsself.models import CVPMVSNet
from mvsself.models.batch import inference_mode
from mvsself.models.cvp_mvsnet import native_bf16_autocast


def test_inference_mode_sets_and_restores_mode_and_autocast():
    net = CVPMVSNet(n_planes=8, conv_autocast="bfloat16").train()
    with inference_mode(net, "off"):
        assert not net.training and net.conv_autocast is None and not torch.is_grad_enabled()
    assert net.training and net.conv_autocast == "bfloat16" and torch.is_grad_enabled()
    with inference_mode(net, None):
        assert net.conv_autocast == "bfloat16"
    with pytest.raises(ValueError, match="got 'bf16'"), inference_mode(net, "bf16"):
        pass


def test_auto_autocast_is_bf16_only_on_cpus_with_native_units():
    assert native_bf16_autocast(torch.device("cuda")) is None
    expected = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    assert native_bf16_autocast(torch.device("cpu")) == ("bfloat16" if expected else None)
    CVPMVSNet(conv_autocast="auto")  # accepted
