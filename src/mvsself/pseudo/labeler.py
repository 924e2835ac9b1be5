"""One pseudo-label round over the training scenes: the stages of ``stages.py`` in order, resumable
(:func:`~mvsself.pseudo.runner.run_stage`).

``PseudoLabeler.run(net, datamodule, round_dir)`` leaves a label for every training view in
``RoundLayout(round_dir).labels_dir`` (the ``pseudo_dir`` the data reads next) and returns the round's
metrics: label coverage and, where ground truth exists, label error (never used for training).

In a distributed run (a process group of several ranks, e.g. under DDP) every rank calls ``run``
and the ranks share each stage's work (:mod:`mvsself.dist`): inference by views (rank 0's
weights on every rank), filtering by views, fusion, surfaces and rendering by scenes. Rank 0
alone opens a stage (removing stale outputs) while the others wait, and finishes it, with the
summary computed once over every rank's results, after all have written theirs; every rank
returns the same ``RoundResult``. The labels are those of one process, bit for bit where the
stages are deterministic (Open3D's Poisson is so only with ``n_threads=1``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from mvsself import dist
from mvsself.data.datamodules import MVSDataModule
from mvsself.data.transforms import resize_camera
from mvsself.eval.depth_metrics import threshold_name
from mvsself.params import check_unit
from mvsself.pseudo.layout import RoundLayout
from mvsself.pseudo.runner import Stage, run_stage
from mvsself.pseudo.stages import (
    DepthFilter,
    FilterStage,
    Fusion,
    Inference,
    InferStage,
    KeepAll,
    weights_fingerprint,
)
from mvsself.pseudo.strategies import LabelStrategy, MeshLabels, RoundParts
from mvsself.recon.filter import ConsistencyFilter
from mvsself.recon.photo_check import PhotometricCheck
from mvsself.recon.shift import PhotometricShift
from mvsself.recon.surface import PoissonSurface
from mvsself.types import Camera, Scene

__all__ = ["Inference", "PseudoLabeler", "RoundResult", "inference_levels", "levels_for", "weights_fingerprint"]

log = logging.getLogger(__name__)


@dataclass
class RoundResult:
    labels_dir: Path
    metrics: dict[str, float] = field(default_factory=dict)


def levels_for(train_levels: int, train_width: int, width: int) -> int:
    return max(1, train_levels + round(math.log2(width / train_width)))


def inference_levels(net: torch.nn.Module, datamodule: MVSDataModule, width: int, n_levels: int | None = None) -> int:
    """``n_levels`` if given, else the network's training levels plus log2(``width`` / training width)."""
    if n_levels:
        return int(n_levels)
    train = datamodule.training_size()
    return levels_for(net.n_levels, train[0], width) if train else net.n_levels


def round_light(datamodule: MVSDataModule, scenes: list[Scene], light: int | None = None) -> int:
    """The light a round infers, shifts and checks its labels under: ``light`` if given, else the first of the test
    lights the scenes have, else their first."""
    if light is not None:
        return light
    lights = scenes[0].lights
    wanted = [l for l in datamodule.lights["test"] if l in lights]
    return wanted[0] if wanted else lights[0]


# the parts of a labeler whose fields ``per_round`` may set round by round
PARTS = ("inference", "consistency", "fusion", "surface", "labels", "shift", "check")


class PseudoLabeler:
    """Algorithm 1, lines 2-6. ``consistency=None`` turns filtering off (:class:`~mvsself.pseudo.stages.KeepAll`),
    ``surface=None`` turns MLF off; ``labels`` makes the labels from the filtered depths (default: the paper's
    :class:`~mvsself.pseudo.strategies.MeshLabels`).

    ``per_round`` sets fields of the parts round by round, a list of one value per round for each:
    ``{"consistency": {"r_max": [2.0, 1.0]}}`` checks round 1's depths within 2 scene units and round 2's
    within 1 (KD-MVS tightens its checks so); :meth:`for_round` gives the labeler of round ``k``.

    ``label_thresholds`` (of the labels' quality against ground truth) are in ``label_thresholds_unit``: scene
    units or the scenes' depth intervals (:class:`~mvsself.pseudo.stages.LabelStage`).
    """

    def __init__(
        self,
        inference: Inference,
        consistency: ConsistencyFilter | None,
        fusion: Fusion,
        surface: PoissonSurface | None,
        label_thresholds: Sequence[float] = (2.0, 4.0, 8.0),
        labels: LabelStrategy | None = None,
        per_round: Mapping[str, Mapping[str, Sequence]] | None = None,
        shift: PhotometricShift | None = None,
        label_thresholds_unit: str = "scene",
        check: PhotometricCheck | None = None,
    ) -> None:
        check_unit(label_thresholds_unit, "label_thresholds_unit")
        self.inference, self.fusion, self.surface, self.shift, self.check = inference, fusion, surface, shift, check
        self.label_thresholds_unit = label_thresholds_unit
        self.labels = MeshLabels() if labels is None else labels
        self.consistency: DepthFilter = KeepAll() if consistency is None else consistency
        self.label_thresholds = tuple(label_thresholds)
        self.per_round = {part: {k: list(v) for k, v in fields.items()} for part, fields in (per_round or {}).items()}
        self._parts = {"inference": inference, "consistency": consistency, "fusion": fusion, "surface": surface}
        self._parts |= {"labels": self.labels, "shift": shift, "check": check}
        for part, fields in self.per_round.items():
            if part not in PARTS:
                raise ValueError(f"per_round sets the fields of {PARTS}, got {part!r}")
            if not dataclasses.is_dataclass(self._parts[part]):
                raise ValueError(f"per_round.{part}: this labeler has no {part} (it is off)")
            known = {f.name for f in dataclasses.fields(self._parts[part])}
            for name, values in fields.items():
                if name not in known:
                    raise ValueError(f"per_round.{part}.{name}: {part} has no field {name!r} (fields: {sorted(known)})")
                if not values:
                    raise ValueError(f"per_round.{part}.{name}: give one value per round, got an empty list")

    def check_rounds(self, rounds: int) -> None:
        """Every ``per_round`` list has one value per round."""
        for part, fields in self.per_round.items():
            for name, values in fields.items():
                if len(values) != rounds:
                    raise ValueError(
                        f"per_round.{part}.{name} has {len(values)} values {values}, one per round is {rounds}"
                    )

    def for_round(self, k: int) -> PseudoLabeler:
        """The labeler of round ``k`` (1-based): ``per_round``'s ``k``-th values in place of the parts' own."""
        if not self.per_round:
            return self
        parts = dict(self._parts)
        for part, fields in self.per_round.items():
            parts[part] = dataclasses.replace(parts[part], **{name: values[k - 1] for name, values in fields.items()})
        return PseudoLabeler(
            **parts, label_thresholds=self.label_thresholds, label_thresholds_unit=self.label_thresholds_unit
        )

    def run(
        self,
        net: torch.nn.Module,
        datamodule: MVSDataModule,
        round_dir: str | Path,
        previous_labels: Path | None = None,
        progress: bool = True,
    ) -> RoundResult:
        """The round's stages in order, each skipped when its manifest says it is complete."""
        stages = self.stages(net, datamodule, RoundLayout(Path(round_dir)), previous_labels)
        summaries = {stage.name: run_stage(stage, progress) for stage in stages}
        return RoundResult(stages[-1].layout.labels_dir, self._metrics(summaries))

    def stages(
        self, net: torch.nn.Module, datamodule: MVSDataModule, layout: RoundLayout, previous_labels: Path | None = None
    ) -> list[Stage]:
        """The round's stages over the training scenes of ``datamodule``, in order, each reading the one before."""
        scenes = datamodule.scenes("train")
        light = self._light(datamodule, scenes)
        dataset = datamodule.dataset(
            "train",
            n_src_views=self.inference.n_src_views,
            lights=(light,),
            image_set=self.inference.image_set,
            image_size=self.inference.image_size,
            depth_source="none",
        )
        height, width = dataset[0]["images"].shape[-2:]
        n_levels = inference_levels(net, datamodule, width, self.inference.n_levels)
        dist.broadcast_module(net)  # every rank infers with rank 0's network (and fingerprints it alike)
        if dist.rank() == 0:
            log.info(
                "pseudo labels: %d views at %dx%d, %d levels -> %s", len(dataset), width, height, n_levels, layout.root
            )
        infer = InferStage(layout, net, dataset, self.inference, light, n_levels)
        device = next(net.parameters()).device
        filtered = FilterStage(layout, scenes, self.consistency, device, infer, spread=self.labels.spread)
        parts = RoundParts(
            layout,
            scenes,
            filtered,
            self.fusion,
            self.surface,
            self.inference.image_set,
            light,
            {s.name: self._training_cameras(datamodule, s) for s in scenes},
            datamodule.training_size(),
            previous_labels,
            self.label_thresholds,
            self.shift,
            device,
            thresholds_unit=self.label_thresholds_unit,
            check=self.check,
        )
        return [infer, filtered, *self.labels.stages(parts)]

    def _metrics(self, summaries: dict[str, dict]) -> dict[str, float]:
        metrics = {f"time/{stage}_s": summary["seconds"] for stage, summary in summaries.items()}
        metrics["kept_fraction"] = summaries["filter"]["kept_fraction"]
        if "fuse" in summaries:
            metrics["points"] = summaries["fuse"]["points"]
        quality = ("coverage", "abs_err", "median_bias", *(threshold_name(t) for t in self.label_thresholds))
        quality += tuple(f"model_{name}" for name in quality[1:])
        quality += ("spread_median", "shift_mean")
        metrics.update({k: summaries["render"][k] for k in quality if k in summaries["render"]})
        return metrics

    def _light(self, datamodule: MVSDataModule, scenes: list[Scene]) -> int:
        return round_light(datamodule, scenes, self.inference.light)

    @staticmethod
    def _training_cameras(datamodule: MVSDataModule, scene: Scene) -> dict[int, Camera]:
        cameras = {v: view.camera for v, view in scene.views.items()}
        if datamodule.image_size is not None:
            cameras = {v: resize_camera(c, datamodule.image_size) for v, c in cameras.items()}
        return cameras
