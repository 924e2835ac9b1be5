"""What a round makes its labels with, after the filter stage: a label strategy is the list of stages that
turn the filtered depths into labels (``pseudo/labels`` in the config).

* :class:`MeshLabels` (``mesh``, the paper's and the default): fuse, Screened Poisson, ray-cast the mesh;
* :class:`ConsistencyLabels` (``consistency``, KD-MVS's hard labels): the filtered depths themselves,
  and with ``spread`` (``soft``) each with the agreeing views' standard deviation.

Every strategy ends with a :class:`~mvsself.pseudo.stages.LabelStage`, so every round leaves the same
files for the data to read (a label per view, and a spread per view where the strategy has one).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import torch

from mvsself.params import ConsistencyLabelsParams, Fusion, MeshLabelsParams
from mvsself.pseudo.layout import RoundLayout
from mvsself.pseudo.runner import Stage
from mvsself.pseudo.stages import FilterStage, FuseStage, LabelStage, SurfaceStage
from mvsself.recon.photo_check import PhotometricCheck
from mvsself.recon.shift import PhotometricShift
from mvsself.recon.surface import PoissonSurface
from mvsself.types import Camera, Scene


@dataclass(frozen=True)
class RoundParts:
    """What a strategy builds its stages from: the round's files and scenes, the filter stage it reads, the
    labeler's fusion and surface settings, and where the labels go."""

    layout: RoundLayout
    scenes: list[Scene]
    filter: FilterStage
    fusion: Fusion
    surface: PoissonSurface | None  # None: MLF off
    image_set: str  # the images the depths were inferred from (the fused points' colours)
    light: int
    cameras: dict[str, dict[int, Camera]]  # the training cameras (the labels' size) per scene
    training_size: tuple[int, int] | None
    previous_labels: Path | None
    thresholds: tuple[float, ...]  # of the label quality
    shift: PhotometricShift | None = None  # the labels' per-scene shift (None: as made)
    device: torch.device | str = "cpu"
    thresholds_unit: str = "scene"  # of the label quality's thresholds: "scene" or "interval"
    check: PhotometricCheck | None = None  # the labels the photographs contradict dropped (None: all kept)


class LabelStrategy(ABC):
    """The stages of a round after its filter stage, the last a :class:`LabelStage`."""

    spread: bool  # whether its labels carry a spread (the filter stage then writes the kept depths' spread)

    @abstractmethod
    def stages(self, parts: RoundParts) -> list[Stage]: ...

    @staticmethod
    def _labels(parts: RoundParts, upstream: FilterStage | SurfaceStage, **options) -> LabelStage:
        return LabelStage(
            parts.layout,
            parts.scenes,
            parts.cameras,
            parts.training_size,
            parts.previous_labels,
            upstream,
            parts.thresholds,
            **options,
            shift=parts.shift,
            check=parts.check,
            light=parts.light,
            device=parts.device,
            thresholds_unit=parts.thresholds_unit,
        )


class MeshLabels(MeshLabelsParams, LabelStrategy):
    """The paper's labels; with the labeler's ``surface`` off (the MLF ablation), the filtered depths."""

    def stages(self, parts: RoundParts) -> list[Stage]:
        spread = {"spread": True, "unchecked_spread": self.unchecked_spread, "spread_unit": self.unit}
        spread = spread if self.spread else {}
        if parts.surface is None:
            return [self._labels(parts, parts.filter, **({"spread": True} if self.spread else {}))]
        fuse = FuseStage(parts.layout, parts.scenes, parts.fusion, parts.image_set, parts.light, parts.filter)
        surface = SurfaceStage(parts.layout, parts.scenes, parts.surface, fuse)
        return [
            fuse,
            surface,
            self._labels(parts, surface, **spread, edge_margin=self.edge_margin, support_px=self.support_px),
        ]


class ConsistencyLabels(ConsistencyLabelsParams, LabelStrategy):
    """The filtered depths at the training size (no fusion, no mesh), with their spread if asked."""

    def stages(self, parts: RoundParts) -> list[Stage]:
        return [self._labels(parts, parts.filter, **({"spread": True} if self.spread else {}))]
