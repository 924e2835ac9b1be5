"""Running a network on a batch of :class:`~mvsself.types.MVSSample` dicts."""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator

import torch
from torch import Tensor, nn
from tqdm import tqdm

from mvsself.models.cvp_mvsnet import CVPMVSNetOutput, check_conv_autocast


def forward_batch(net: nn.Module, batch: dict, n_levels: int | None = None) -> CVPMVSNetOutput:
    """``net(images, intrinsics, extrinsics, depth_min, depth_max)`` with the batch's tensors."""
    return net(
        batch["images"],
        batch["intrinsics"],
        batch["extrinsics"],
        batch["depth_min"],
        batch["depth_max"],
        n_levels=n_levels,
    )


@contextlib.contextmanager
def inference_mode(net: nn.Module, autocast: str | None = None) -> Iterator[None]:
    """``net`` in eval mode without autograd inside the block, with ``conv_autocast=autocast``
    (``None``: its own setting; ``"off"``: fp32); the previous state comes back afterwards."""
    if autocast != "off":
        check_conv_autocast(autocast)
    was_training, previous = net.training, getattr(net, "conv_autocast", None)
    net.eval()
    if autocast is not None and hasattr(net, "conv_autocast"):
        net.conv_autocast = None if autocast == "off" else autocast
    try:
        with torch.no_grad():
            yield
    finally:
        net.train(was_training)
        if hasattr(net, "conv_autocast"):
            net.conv_autocast = previous


def predict_sample(net: nn.Module, sample: dict, n_levels: int | None = None) -> CVPMVSNetOutput:
    """The network on one :class:`~mvsself.types.MVSSample` (no batch dimension), on the network's device."""
    device = next(net.parameters()).device
    batch = {k: v.unsqueeze(0).to(device) if isinstance(v, Tensor) else [v] for k, v in sample.items()}
    return forward_batch(net, batch, n_levels)


def predict_views(
    net: nn.Module,
    dataset,
    indices: Iterable[int],
    n_levels: int | None = None,
    autocast: str | None = None,
    progress: bool = True,
    desc: str = "predict",
) -> Iterator[tuple[dict, CVPMVSNetOutput]]:
    """``(sample, output)`` for the samples ``indices`` of ``dataset``, in order, with ``net`` in
    :func:`inference_mode`: the one inference loop of evaluation and of the pseudo labels."""
    indices = list(indices)
    with inference_mode(net, autocast):
        for i in tqdm(indices, desc=desc, disable=not progress, leave=False):
            sample = dataset[i]
            yield sample, predict_sample(net, sample, n_levels)
