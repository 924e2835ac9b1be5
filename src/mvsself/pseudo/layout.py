"""The files of one pseudo-label round: the only place their names are spelled.

One folder per stage under the round's folder, per scene ``S``::

    infer/S/{view:08d}_depth.pfm  _conf.pfm  _cam.txt   depth, confidence and the camera they were inferred with
    filter/S/{view:08d}.pfm                            fused depths (0 = filtered out)
    filter/S/{view:08d}_spread.pfm                     their spread (labels with a spread only)
    fuse/S.ply                                         points, colours, normals
    surface/S.ply                                      triangle mesh (absent when the scene was skipped)
    labels/S/{view:08d}.pfm                            pseudo labels at training resolution (0 = no label)
    labels/S/{view:08d}_spread.pfm                     their spread (labels with a spread only)
    labels/S/shift.json                                the shift added to the scene's labels and its cost curve
                                                       (with ``pseudo.shift`` only)

and ``manifest.json`` in each stage's folder (:class:`~mvsself.pseudo.manifest.StageDir`). The
labels folder is what the data reads as its ``pseudo_dir`` (:func:`~mvsself.data.dataset.pseudo_label_path`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, NamedTuple

from mvsself.data.dataset import pseudo_label_path, pseudo_spread_path


class InferredFiles(NamedTuple):
    """One view's inference outputs; the depth is written last, so its presence marks the view done."""

    depth: Path
    confidence: Path
    camera: Path


@dataclass(frozen=True)
class RoundLayout:
    """The paths of a round in folder ``root``. The stage folders' names are also the stages' names in
    their manifests' fingerprints: renaming one would make every round on disk stale."""

    root: Path

    INFER: ClassVar[str] = "infer"
    FILTER: ClassVar[str] = "filter"
    FUSE: ClassVar[str] = "fuse"
    SURFACE: ClassVar[str] = "surface"
    LABELS: ClassVar[str] = "labels"

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    def stage_dir(self, stage: str) -> Path:
        return self.root / stage

    @property
    def labels_dir(self) -> Path:
        """The round's result: the ``pseudo_dir`` the next training reads."""
        return self.stage_dir(self.LABELS)

    def inferred(self, scene: str, view: int) -> InferredFiles:
        base = self.stage_dir(self.INFER) / scene / f"{view:08d}"
        return InferredFiles(Path(f"{base}_depth.pfm"), Path(f"{base}_conf.pfm"), Path(f"{base}_cam.txt"))

    def filtered(self, scene: str, view: int) -> Path:
        return self.stage_dir(self.FILTER) / scene / f"{view:08d}.pfm"

    def filtered_spread(self, scene: str, view: int) -> Path:
        return pseudo_spread_path(self.stage_dir(self.FILTER), scene, view)

    def cloud(self, scene: str) -> Path:
        return self.stage_dir(self.FUSE) / f"{scene}.ply"

    def mesh(self, scene: str) -> Path:
        return self.stage_dir(self.SURFACE) / f"{scene}.ply"

    def label(self, scene: str, view: int) -> Path:
        return pseudo_label_path(self.labels_dir, scene, view)

    def label_spread(self, scene: str, view: int) -> Path:
        return pseudo_spread_path(self.labels_dir, scene, view)

    def label_shift(self, scene: str) -> Path:
        return self.labels_dir / scene / "shift.json"
