"""Loading CVP-MVSNet weights: reference checkpoints, DataParallel state dicts, Lightning checkpoints.

Plain weight files are ``.pt`` (``checkpoints/unsup_final.pt``, ``iter<k>.pt``); ``.ckpt`` is Lightning's own
checkpoints (``unsup-last.ckpt``, ``self-last.ckpt``). Accepted files (``torch.load``-able):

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

import logging
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from mvsself.io.atomic import atomic_write
from mvsself.io.errors import MVSFormatError
from mvsself.models.cvp_mvsnet import CVPMVSNet

__all__ = [
    "checked_state_dict",
    "extract_state_dict",
    "load_reference_checkpoint",
    "load_weights",
    "read_checkpoint",
    "strip_prefix",
    "weights_path",
    "write_weights",
]

log = logging.getLogger(__name__)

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


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> Any:
    """``torch.load`` with the safe unpickler; a missing file or one that is no PyTorch checkpoint
    raises an error that names the file and says which (and never suggests unsafe loading)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path}: no such file")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # UnpicklingError, RuntimeError or EOFError by what is wrong; their text
        # advises unsafe loading, so only the kind is passed on
        kind = type(error).__name__
        raise MVSFormatError(path, f"not a PyTorch checkpoint of plain tensors (torch.load: {kind})") from None


def checked_state_dict(net: torch.nn.Module, path: str | Path, prefix: str | None = None) -> dict[str, Tensor]:
    """The network state dict in the checkpoint file ``path`` (any format :func:`extract_state_dict` reads),
    checked to load strictly into ``net``: errors name the file and what is wrong (no CVP-MVSNet weights,
    missing or unexpected keys, other shapes: another architecture). ``net`` may be on the meta device: only
    its keys and shapes are compared."""
    checkpoint = read_checkpoint(path)
    try:
        state = extract_state_dict(checkpoint, prefix)
    except (KeyError, TypeError) as error:
        raise MVSFormatError(path, f"not a CVP-MVSNet checkpoint: {error.args[0]}") from None
    expected = net.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        parts = [f"{len(missing)} missing ({', '.join(missing[:3])}...)" if missing else ""]
        parts += [f"{len(unexpected)} unexpected ({', '.join(unexpected[:3])}...)" if unexpected else ""]
        raise MVSFormatError(path, f"weights of another architecture: keys {'; '.join(p for p in parts if p)}")
    shapes = [k for k, v in expected.items() if tuple(state[k].shape) != tuple(v.shape)]
    if shapes:
        k = shapes[0]
        raise MVSFormatError(
            path,
            f"weights of another architecture: {len(shapes)} tensors of other shapes, e.g. {k} "
            f"{tuple(state[k].shape)} instead of {tuple(expected[k].shape)} (check the model config)",
        )
    return state


def load_weights(net: torch.nn.Module, path: str | Path, prefix: str | None = None) -> torch.nn.Module:
    """``net`` loaded strictly from the checkpoint file ``path`` (checked by :func:`checked_state_dict`)."""
    net.load_state_dict(checked_state_dict(net, path, prefix), strict=True)
    return net


def write_weights(path: str | Path, net: torch.nn.Module, stage: str) -> None:
    """``{"state_dict", "stage"}`` to ``path`` atomically: a kill leaves the old file or the whole new one."""
    with atomic_write(path) as f:
        torch.save({"state_dict": net.state_dict(), "stage": stage}, f)


def weights_path(path: str | Path) -> Path:
    """``path``, a plain-weights ``.pt``; where only the ``.ckpt`` of that name exists (what versions before
    0.2 wrote: ``unsup_final.ckpt``, ``iter<k>.ckpt``), that one, with a deprecation message."""
    path = Path(path)
    legacy = path.with_suffix(".ckpt")
    if path.suffix != ".pt" or path.exists() or not legacy.is_file():
        return path
    message = (
        f"{legacy}: plain weights are now named .pt ({path.name}); rename the file, the old name will stop loading"
    )
    warnings.warn(message, DeprecationWarning, stacklevel=2)
    log.warning(message)
    return legacy
