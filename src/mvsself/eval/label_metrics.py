"""How good a round's pseudo labels are: coverage and, against ground truth where it exists, their error
and that of the depths they were made from. Ground truth is never used for training."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mvsself.data.transforms import resize_depth
from mvsself.eval.depth_metrics import threshold_name
from mvsself.eval.regions import depth_edges
from mvsself.io import read_pfm


class LabelledView(NamedTuple):
    """One view's label file, its ground-truth depth (``None``: none) and the model depth the label was
    made from (``None``: not compared), each PFM; the latter two are compared at the label's size."""

    label: Path
    ground_truth: Path | None = None
    model: Path | None = None


def label_quality(views: Iterable[LabelledView], thresholds: Sequence[float]) -> dict[str, float]:
    """``coverage`` (labelled share of all pixels) and, over the pixels with a label and ground truth (and a
    model depth, where one is given): mean absolute error ``abs_err``, median signed error ``median_bias``
    (below 0: nearer the camera) and the shares within ``thresholds`` (``within_2`` ...), of the labels and,
    prefixed ``model_``, of the model depths on the same pixels. Self-training can only help where the labels
    beat the model. The same by region, ``edges/...`` and ``interior/...`` (and ``model_edges/...``): within 2
    pixels of a depth edge of the truth or not (:func:`~mvsself.eval.regions.depth_edges`)."""
    labelled = pixels = 0
    errors: dict[str, list[np.ndarray]] = {"label": [], "model": []}
    by_region: dict[str, list[np.ndarray]] = {f"{n}{r}": [] for n in ("", "model_") for r in ("edges/", "interior/")}
    for view in views:
        label = read_pfm(view.label)
        labelled, pixels = labelled + int((label > 0).sum()), pixels + label.size
        if view.ground_truth is None:
            continue
        size = (label.shape[1], label.shape[0])
        gt = resize_depth(read_pfm(view.ground_truth), size)
        estimates = {"label": label}
        if view.model is not None:
            # block means of the model's depths: none where a block straddles an edge, compared nowhere
            estimates["model"] = resize_depth(read_pfm(view.model), size)
        compared = np.logical_and.reduce([gt > 0, *(estimate > 0 for estimate in estimates.values())])
        edges = depth_edges(gt)
        for name, estimate in estimates.items():
            errors[name].append((estimate[compared] - gt[compared]).astype(np.float64))
            prefix = "" if name == "label" else "model_"
            for region, where in (("edges/", edges), ("interior/", ~edges)):
                by_region[prefix + region].append((estimate - gt)[compared & where].astype(np.float64))
    out = {"coverage": labelled / max(pixels, 1)}
    out.update(_error_summary(errors["label"], thresholds, prefix=""))
    out.update(_error_summary(errors["model"], thresholds, prefix="model_"))
    for prefix, signed in by_region.items():
        out.update(_error_summary(signed, thresholds, prefix=prefix))
    return out


def _error_summary(signed: list[np.ndarray], thresholds: Sequence[float], prefix: str) -> dict[str, float]:
    errors = np.concatenate(signed) if signed else np.zeros(0)
    if not errors.size:
        return {}
    absolute = np.abs(errors)
    out = {f"{prefix}abs_err": float(absolute.mean()), f"{prefix}median_bias": float(np.median(errors))}
    out.update({f"{prefix}{threshold_name(t)}": float((absolute <= t).mean()) for t in thresholds})
    return out
