"""conf/model/cvp_mvsnet.yaml is the single source of the backbone's hyperparameters."""

from __future__ import annotations

import inspect
from pathlib import Path

from omegaconf import OmegaConf

from mvsself.models import CVPMVSNet

CONFIG = Path(__file__).resolve().parents[2] / "src" / "mvsself" / "conf" / "model" / "cvp_mvsnet.yaml"


def _normalise(value):
    return list(value) if isinstance(value, tuple | list) else value


# Deliberate differences between the config and the code's defaults (none at present).
CONFIG_CHOICES: dict = {}


def test_config_lists_every_constructor_argument_with_the_code_default():
    cfg = OmegaConf.to_container(OmegaConf.load(CONFIG), resolve=True)
    assert cfg.pop("_target_") == "mvsself.models.CVPMVSNet"
    params = inspect.signature(CVPMVSNet.__init__).parameters
    defaults = {name: p.default for name, p in params.items() if name != "self"} | CONFIG_CHOICES
    assert set(cfg) == set(defaults)  # nothing hidden in code, nothing ignored in the file
    assert {k: _normalise(v) for k, v in cfg.items()} == {k: _normalise(v) for k, v in defaults.items()}


def test_config_instantiates_the_reference_architecture():
    import hydra

    model = hydra.utils.instantiate(OmegaConf.load(CONFIG))
    assert isinstance(model, CVPMVSNet)
    assert sum(p.numel() for p in model.parameters()) == 551_585
    assert model.n_levels == 2 and model.n_planes == 48 and model.n_residual == 8
