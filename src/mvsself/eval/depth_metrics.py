"""Depth-map metrics against a label, as a torchmetrics ``Metric`` (sums, so correct under DDP).

Over the labelled pixels (``mask``; label 0 = none): ``abs_err`` mean absolute error (scene
units), ``rel_err`` mean absolute relative error, ``bias`` mean signed error (depth - label; negative:
nearer the camera than the label), ``median_bias`` its median (the lean of the bulk of the pixels, which
the tails decide the mean of; from a histogram of ``BIAS_BINS`` bins of the smallest threshold / 40,
outliers in the end bins), ``within_<t>`` fraction with error <= t.

The thresholds are in scene units times ``scale``: 1 (``depth_thresholds_unit: scene``), or the depth interval of
the evaluated scenes' cameras (``interval``, :func:`threshold_scale`); the metrics keep the thresholds' names
(``within_2``: within 2 depth intervals) and the errors stay in scene units.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import torch
from torch import Tensor
from torchmetrics import Metric
from tqdm import tqdm

from mvsself import dist
from mvsself.models.batch import forward_batch
from mvsself.params import check_unit, scene_interval
from mvsself.types import Scene

BIAS_BINS = 2000


def threshold_name(threshold: float) -> str:
    return f"within_{threshold:g}"


def threshold_scale(unit: str, scenes: Iterable[Scene]) -> float:
    """Scene units per unit of the depth thresholds: 1 for ``unit`` "scene", for "interval" the median depth
    interval of the cam files of every view of ``scenes`` (one number for a set of scenes: the means they pool are
    in scene units; a scene's own interval for one scene, and for several of one rig, DTU's or the built-in data's)."""
    check_unit(unit, "depth_thresholds_unit")
    if unit == "scene":
        return 1.0
    return scene_interval(scene.views[v].camera for scene in scenes for v in sorted(scene.pairs))


def named_as_given(metrics: Mapping[str, float], resolved: Sequence[float], thresholds: Sequence[float]) -> dict:
    """``metrics`` measured at the thresholds ``resolved`` (scene units), each ``within_<resolved>`` entry (also
    prefixed: ``depth/within_...``, ``model_within_...``) renamed by the threshold as given in ``thresholds``."""
    names = {threshold_name(r): threshold_name(t) for r, t in zip(resolved, thresholds, strict=True)}
    out = {}
    for key, value in metrics.items():
        head, found, tail = key.rpartition("within_")
        name = found + tail
        out[head + names[name] if found and name in names else key] = value
    return out


class DepthMetrics(Metric):
    full_state_update = False

    def __init__(self, thresholds: Sequence[float] = (2.0, 4.0, 8.0), scale: float = 1.0, **kwargs) -> None:
        """``thresholds`` in units of ``scale`` scene units (:func:`threshold_scale`)."""
        super().__init__(**kwargs)
        self.thresholds = tuple(float(t) for t in thresholds)
        self.scale = float(scale)
        self.add_state("abs_sum", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("rel_sum", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("signed_sum", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("within", default=torch.zeros(len(self.thresholds), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("signed_hist", default=torch.zeros(BIAS_BINS, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, depth: Tensor, label: Tensor, mask: Tensor | None = None) -> None:
        """``depth``, ``label`` ``(B, H, W)``; ``mask`` defaults to ``label > 0``."""
        mask = label > 0 if mask is None else mask & (label > 0)
        signed = (depth[mask] - label[mask]).double()
        error = signed.abs()
        self.abs_sum += error.sum()
        self.signed_sum += signed.sum()
        self.rel_sum += (error / label[mask].double()).sum()
        if self.thresholds:
            self.within += torch.stack([(error <= t * self.scale).sum() for t in self.thresholds]).double()
        self.count += mask.sum()
        width = bias_bin_width(self.thresholds, self.scale)
        index = (signed / width + BIAS_BINS / 2).floor().clamp(0, BIAS_BINS - 1).long()
        self.signed_hist += torch.bincount(index, minlength=BIAS_BINS).double()

    def compute(self) -> dict[str, Tensor]:
        return depth_errors(self.metric_state, self.thresholds, self.scale)


def depth_errors(sums: Mapping[str, Tensor], thresholds: Sequence[float], scale: float = 1.0) -> dict[str, Tensor]:
    """The means from a :class:`DepthMetrics` state (its sums; no pixels: 0) of ``thresholds`` and ``scale``."""
    n = sums["count"].clamp_min(1)
    result = {"abs_err": sums["abs_sum"] / n, "rel_err": sums["rel_sum"] / n, "bias": sums["signed_sum"] / n}
    result.update({threshold_name(t): sums["within"][i] / n for i, t in enumerate(thresholds)})
    if "signed_hist" in sums:
        result["median_bias"] = histogram_median(sums["signed_hist"], bias_bin_width(thresholds, scale))
    return result


def bias_bin_width(thresholds: Sequence[float], scale: float = 1.0) -> float:
    """The bins of the signed errors' histogram (scene units): a 40th of the smallest threshold."""
    return min(thresholds, default=2.0) * scale / 40


def histogram_median(counts: Tensor, width: float) -> Tensor:
    """The median of values binned as ``DepthMetrics`` bins them, linear within its bin (no values: 0)."""
    total = counts.sum()
    if total <= 0:
        return torch.zeros((), dtype=torch.float64)
    cumulative = counts.cumsum(0)
    i = int(torch.searchsorted(cumulative, total / 2))
    below = cumulative[i - 1] if i > 0 else torch.zeros((), dtype=torch.float64)
    inside = (total / 2 - below) / counts[i].clamp_min(1)
    return (i + inside - BIAS_BINS / 2) * width


def merged_depth_errors(
    shares: Sequence[Mapping[str, Tensor]], thresholds: Sequence[float], scale: float = 1.0
) -> dict[str, float]:
    """The means over several shares' :class:`DepthMetrics` states (the ranks' of a split, say)."""
    sums = {key: sum(share[key].cpu() for share in shares) for key in shares[0]}
    return {k: float(v) for k, v in depth_errors(sums, thresholds, scale).items()}


@torch.no_grad()
def depth_error_sums(
    net,
    loader,
    thresholds: Sequence[float],
    n_levels: int | None = None,
    progress: bool = True,
    desc: str = "",
    scale: float = 1.0,
) -> dict[str, Tensor]:
    """Run ``net`` over ``loader`` (batches with ``depth``) -> the :class:`DepthMetrics` state, on the CPU."""
    was_training = net.training
    net.eval()
    device = next(net.parameters()).device
    metric = DepthMetrics(thresholds, scale, sync_on_compute=False).to(device)
    for batch in tqdm(loader, desc=desc, disable=not progress, leave=False):
        if "depth" not in batch:
            raise ValueError("depth evaluation needs labelled samples (data.depth_source for this split is 'none')")
        batch = {k: v.to(device) if isinstance(v, Tensor) else v for k, v in batch.items()}
        out = forward_batch(net, batch, n_levels)
        metric.update(out.depth, batch["depth"], batch["depth_mask"])
    net.train(was_training)
    return {k: v.cpu() for k, v in metric.metric_state.items()}


def evaluate_depth(
    net,
    loader,
    thresholds: Sequence[float],
    n_levels: int | None = None,
    progress: bool = True,
    desc: str = "depth eval",
    scale: float = 1.0,
) -> dict[str, float]:
    """Run ``net`` over ``loader`` -> ``{"depth/abs_err": ..., ...}``, the thresholds in units of ``scale`` scene
    units (:func:`threshold_scale`).

    Under DDP every rank runs its own ``loader`` (its share) and gets the means over all of them;
    a failure on one rank raises on all (:func:`mvsself.dist.gather`) instead of leaving them waiting.
    """
    shares = dist.gather(lambda: depth_error_sums(net, loader, thresholds, n_levels, progress, desc, scale))
    return {f"depth/{k}": v for k, v in merged_depth_errors(shares, thresholds, scale).items()}
