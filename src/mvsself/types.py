"""The one data contract: what every dataset parses into and every model consumes.

Parsers (``mvsself.data.layouts``) turn folders on disk (DTU training layout, MVSNet test
layout, the built-in synthetic data) into :class:`Scene` objects; nothing downstream
knows a dataset's folder names. Datasets turn scenes into :class:`MVSSample` dicts, which
the default collate stacks into batches with a leading batch dimension ``B``.

Layouts (view 0 is the reference, pyramid level 0 is full resolution):

=================  ==================  ==========================================
key                sample shape        meaning
=================  ==================  ==========================================
``images``         ``(V, 3, H, W)``    float32 RGB in [0, 1]
``intrinsics``     ``(V, 3, 3)``       ``K`` for exactly this ``H x W``
``extrinsics``     ``(V, 4, 4)``       world->camera (``cam_T_world``)
``depth_min``      ``()``              reference depth range, scene units
``depth_max``      ``()``
``depth``          ``(H, W)``          reference depth label, 0 = no label (if any)
``depth_mask``     ``(H, W)``          bool, where ``depth`` is a label
``depth_spread``   ``(H, W)``          the label's spread, scene units (labels that have one)
``view_ids``       ``(V,)``            int64 view ids in the scene
``scene``          ``str``             scene name, e.g. ``scan24``
``light``          ``()``              int64 lighting index (-1 = single lighting)
=================  ==================  ==========================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, TypedDict

import numpy as np

from mvsself.params import scene_interval

if TYPE_CHECKING:  # annotations only: the data contract and the file readers import without torch
    from torch import Tensor


@dataclass(frozen=True)
class Camera:
    """A calibrated camera as read from an MVSNet ``*_cam.txt`` file.

    ``K`` refers to an image of ``image_size`` = (width, height) pixels when that is known
    (``None`` until an image of the view has been matched to it).
    """

    K: np.ndarray  # (3, 3) float64
    cam_T_world: np.ndarray  # (4, 4) float64, world -> camera
    depth_min: float
    depth_interval: float
    depth_num: int | None = None
    depth_max_file: float | None = None
    image_size: tuple[int, int] | None = None

    def depth_max(self, default_num: int = 192) -> float:
        """Upper depth bound: the file's own value, else ``depth_min + interval * num``."""
        if self.depth_max_file is not None:
            return self.depth_max_file
        return self.depth_min + self.depth_interval * (self.depth_num or default_num)


@dataclass(frozen=True)
class View:
    """One camera position of a scene and the files that belong to it."""

    view_id: int
    camera: Camera
    images: dict[int, Path]  # lighting index -> image at training resolution (-1: single lighting)
    hr_images: dict[int, Path] = field(default_factory=dict)  # same, high resolution (for HRR)
    depth: Path | None = None  # ground-truth depth (PFM), if the dataset has it
    mask: Path | None = None  # foreground mask (PNG, 255 = object), if any

    def image_files(self, image_set: str) -> dict[int, Path]:
        """The images of ``image_set`` (``train`` or ``hr``), by lighting index."""
        return self.hr_images if image_set == "hr" else self.images


@dataclass(frozen=True)
class EvalGroundTruth:
    """Point-cloud evaluation ground truth of a scene (all optional): DTU's files or a T&T folder."""

    points: Path | None = None  # STL points PLY
    obs_mask: Path | None = None  # ObsMask{N}_10.mat
    plane: Path | None = None  # Plane{N}.mat
    tanks: Path | None = None  # folder with {scene}.ply, {scene}.json, {scene}_trans.txt
    # the reconstruction's own camera trajectory (T&T .log, camera-to-world, one pose per camera of the
    # ground truth's {scene}_COLMAP_SfM.log): scored by trajectory alignment instead of _trans.txt alone
    trajectory: Path | None = None


@dataclass(frozen=True)
class Scene:
    """A scene: its views, their source-view ranking and any ground truth."""

    name: str
    views: dict[int, View]
    pairs: dict[int, list[tuple[int, float]]]  # reference id -> [(source id, score), ...] best first
    eval_gt: EvalGroundTruth = field(default_factory=EvalGroundTruth)

    @property
    def lights(self) -> list[int]:
        return sorted(next(iter(self.views.values())).images)

    @property
    def depth_interval(self) -> float:
        """The unit of the scene's lengths given in intervals: the median depth interval of its paired views'
        cam files (:func:`mvsself.params.scene_interval`)."""
        return scene_interval(self.views[v].camera for v in sorted(self.pairs))


class MVSSample(TypedDict, total=False):
    """One reference view with its source views; see the module docstring for shapes."""

    images: Tensor
    intrinsics: Tensor
    extrinsics: Tensor
    depth_min: Tensor
    depth_max: Tensor
    scene_interval: Tensor
    depth: Tensor
    depth_mask: Tensor
    depth_spread: Tensor
    view_ids: Tensor
    scene: str
    light: Tensor
