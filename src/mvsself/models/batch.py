"""Running a network on a batch of :class:`~mvsself.types.MVSSample` dicts."""

from __future__ import annotations

from torch import nn

from mvsself.models.cvp_mvsnet import CVPMVSNetOutput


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
