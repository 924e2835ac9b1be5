"""Loading CVP-MVSNet weights: reference checkpoints, DataParallel state dicts, Lightning checkpoints.

Accepted files (``torch.load``-able):

* the reference format ``{'epoch', 'model': state_dict, 'optimizer'}``;
* a bare state dict;
* either of them with DataParallel's ``module.`` prefix;
* a Lightning checkpoint ``{'state_dict': ..., ...}`` whose network lives under an attribute
  (e.g. ``net.``); other entries of the LightningModule (losses, VGG, ...) are ignored.

The prefix is found from the first key ending in ``featurePyramid.conv0aa.0.weight`` unless one is
given. Loading is strict: every parameter and buffer of the model must be present, nothing extra
under the prefix.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from mvsself.models.cvp_mvsnet import CVPMVSNet

__all__ = ["extract_state_dict", "load_reference_checkpoint", "strip_prefix"]

_ANCHOR = "featurePyramid.conv0aa.0.weight"


def strip_prefix(state_dict: Mapping[str, Tensor], prefix: str) -> dict[str, Tensor]:
    """The entries whose key starts with ``prefix``, with it removed. Raises if there are none."""
    if not prefix:
        return dict(state_dict)
    out = {k[len(prefix) :]: v for k, v in state_dict.items() if k.startswith(prefix)}
    if not out:
        raise KeyError(f"no key of the state dict starts with {prefix!r}")
    return out


def extract_state_dict(checkpoint: Mapping[str, Any], prefix: str | None = None) -> dict[str, Tensor]:
    """The network's state dict (reference names) from any accepted checkpoint object.

    Args:
        checkpoint: what ``torch.load`` returned.
        prefix: the prefix in front of the network's names (``"net."``, ``"module."``); ``None``
            finds it from the key ending in ``featurePyramid.conv0aa.0.weight``.
    """
    if not isinstance(checkpoint, Mapping):
        raise TypeError(f"expected a checkpoint dict, got {type(checkpoint).__name__}")
    state = checkpoint
    for key in ("model", "state_dict"):
        if isinstance(checkpoint.get(key), Mapping):
            state = checkpoint[key]
            break
    if prefix is None:
        anchors = [k for k in state if isinstance(k, str) and k.endswith(_ANCHOR)]
        if not anchors:
            raise KeyError(f"no CVP-MVSNet weights found (no key ending in {_ANCHOR!r})")
        if len(anchors) > 1:
            raise KeyError(f"several CVP-MVSNet networks in the checkpoint ({anchors}); pass prefix=")
        prefix = anchors[0][: -len(_ANCHOR)]
    return strip_prefix(state, prefix)


def load_reference_checkpoint(
    path: str | Path,
    *,
    prefix: str | None = None,
    map_location: str | torch.device = "cpu",
    weights_only: bool = True,
    **model_kwargs: Any,
) -> CVPMVSNet:
    """A :class:`CVPMVSNet` built with ``model_kwargs`` and loaded strictly from ``path``.

    ``weights_only=True`` (the safe unpickler) reads reference checkpoints and Lightning ones
    whose hyperparameters are plain containers; pass ``False`` only for files you trust.
    """
    checkpoint = torch.load(Path(path), map_location=map_location, weights_only=weights_only)
    model = CVPMVSNet(**model_kwargs)
    model.load_state_dict(extract_state_dict(checkpoint, prefix), strict=True)
    return model
