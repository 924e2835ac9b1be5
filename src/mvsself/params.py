"""The parameter objects of the stages: frozen (or checked) dataclasses that import neither torch nor Open3D.

Each is the single definition of its fields, defaults and checks. The classes that do the work extend or take
them (:class:`~mvsself.recon.filter.ConsistencyFilter`, :class:`~mvsself.recon.surface.PoissonSurface`, the
pseudo-label round's :class:`Inference` and :class:`Fusion`, the synthetic generator), and the config schema
(:mod:`mvsself.conf.schema`) is derived from them, so ``--help`` and ``--cfg job`` check a config without
loading the training code.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

if TYPE_CHECKING:  # typing.Self is Python 3.11's; the package supports 3.10
    from typing_extensions import Self

# The units a length of the pseudo-label round or of the depth metrics may be given in (docs/method.md,
# "Conventions"): "scene", the scene's own units (mm on DTU, the built-in data's DTU-like millimetres), or
# "interval", the scene's depth interval (:func:`scene_interval`: the cam files' plane step), which structure from
# motion's arbitrary units scale with. Each node with a length has a ``unit`` field; "scene" is every default.
LENGTH_UNITS = ("scene", "interval")


class _HasInterval(Protocol):
    depth_interval: float


def scene_interval(cameras: Iterable[_HasInterval]) -> float:
    """A scene's depth interval: the median ``depth_interval`` of its cameras (the cam files' plane step), the
    unit of every length given with ``unit: interval`` (and of the labels' shift search)."""
    import numpy as np  # here: importing the parameters stays light (the command line's start-up checks)

    intervals = [float(c.depth_interval) for c in cameras]
    if not intervals:
        raise ValueError("a scene's depth interval needs at least one camera")
    interval = float(np.median(intervals))
    if not interval > 0:
        raise ValueError(f"the cameras' depth interval must be positive for lengths in intervals, got {interval}")
    return interval


def check_unit(unit: str, where: str) -> None:
    """``unit`` is one of :data:`LENGTH_UNITS`; else a ``ValueError`` naming ``where``."""
    if unit not in LENGTH_UNITS:
        raise ValueError(f"{where} must be one of {LENGTH_UNITS}, got {unit!r}")


def in_scene_units(value: float | None, unit: str, interval: float) -> float | None:
    """``value`` (``None``: off) given in ``unit`` as scene units, for a scene whose depth interval is ``interval``."""
    if value is None or unit == "scene":
        return value
    check_unit(unit, "unit")
    return value * interval


_P = TypeVar("_P")


def _resolved(params: _P, interval: float, *lengths: str) -> _P:
    """``params`` with its ``lengths`` fields in scene units (``unit`` "scene"), for a scene of ``interval``."""
    if params.unit == "scene":
        return params
    values: dict[str, Any] = {name: in_scene_units(getattr(params, name), params.unit, interval) for name in lengths}
    return dataclasses.replace(params, **values, unit="scene")


# The synthetic data's on-disk format; part of every generator fingerprint.
# 2: the test scans carry object masks (masks/{view:08d}.png).
FORMAT_VERSION = 2


@dataclass(frozen=True)
class ConsistencyParams:
    """Multi-view consistency (see :mod:`mvsself.recon.filter`): a depth agrees with a neighbour view within
    ``r_max`` -- in ``unit`` (scene units or the scene's depth intervals), or with ``relative`` a fraction of the
    depth -- and is kept when more than ``n_min`` neighbours agree. ``pixel_max`` and ``disparity_max`` are pixels."""

    r_max: float | None = 2.0
    relative: bool = False
    n_min: int = 2
    # Neighbours of a view: its best `n_neighbors` source views in pair.txt (null = every other view).
    n_neighbors: int | None = 10
    min_confidence: float | None = None
    pixel_max: float | None = None
    disparity_max: float | None = None
    average: bool = False
    unique: bool = False
    # Source views compared at once (bounds memory: about 80 bytes per reference pixel and view).
    chunk_views: int = 4
    # r_max's unit when not relative: "scene" or "interval" (the scene's depth interval, resolved per scene)
    unit: str = "scene"

    def __post_init__(self) -> None:
        check_unit(self.unit, "consistency unit")
        if self.relative and self.unit != "scene":
            raise ValueError(
                f"r_max is a fraction of the depth with relative: true; unit {self.unit!r} needs relative: false"
            )
        for name in ("r_max", "pixel_max", "disparity_max"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be positive or null, got {value}")
        if self.r_max is None and self.pixel_max is None and self.disparity_max is None:
            raise ValueError("set at least one of r_max, pixel_max and disparity_max")
        if self.n_min < 0:
            raise ValueError(f"n_min must be >= 0, got {self.n_min}")
        if self.n_neighbors is not None and self.n_neighbors < 1:
            raise ValueError(f"n_neighbors must be >= 1 or null, got {self.n_neighbors}")
        if self.min_confidence is not None and not 0 <= self.min_confidence <= 1:
            raise ValueError(f"min_confidence must be in [0, 1] or null, got {self.min_confidence}")
        if self.chunk_views < 1:
            raise ValueError(f"chunk_views must be >= 1, got {self.chunk_views}")

    def for_scene(self, interval: float) -> Self:
        """These parameters with ``r_max`` in scene units, for a scene whose depth interval is ``interval``."""
        return _resolved(self, interval, "r_max")


@dataclass(frozen=True)
class PoissonParams:
    """Screened Poisson (see :mod:`mvsself.recon.surface`)."""

    depth: int = 9  # octree depth: the grid is at most 2^depth per side (reference: 11-12 on DTU)
    density_quantile: float = 0.05
    scale: float = 1.1  # reconstruction cube / bounding cube of the samples
    point_weight: float = 4.0  # screening: how strongly the surface is pulled through the points
    samples_per_node: float = 1.5
    linear_fit: bool = False
    min_points: int = 100
    # Open3D's threads: -1 every core of the machine, "per_rank" this process's share of its node's cores
    # (dist.cpus_per_rank: several ranks on a node each surface their own scenes at once)
    n_threads: int | str = -1
    # remove the surface farther than this from every input point (null: off), in `unit`
    max_distance: float | None = None
    # max_distance's unit: "scene" or "interval" (the scene's depth interval, resolved per scene); every other
    # parameter is relative to the samples' bounding cube, so the surface of a scaled scene is the scaled surface
    unit: str = "scene"

    def __post_init__(self) -> None:
        check_unit(self.unit, "surface unit")
        if not 1 <= self.depth <= 16:
            raise ValueError(f"Poisson octree depth must be in 1..16, got {self.depth}")
        if not 0 <= self.density_quantile < 1:
            raise ValueError(f"density_quantile must be in [0, 1), got {self.density_quantile}")
        if self.max_distance is not None and not self.max_distance > 0:
            raise ValueError(f"max_distance must be positive or null, got {self.max_distance}")
        counted = isinstance(self.n_threads, int) and (self.n_threads == -1 or self.n_threads >= 1)
        if self.n_threads != "per_rank" and not counted:
            raise ValueError(f"n_threads must be -1, a positive integer or 'per_rank', got {self.n_threads!r}")

    def for_scene(self, interval: float) -> Self:
        """These parameters with ``max_distance`` in scene units, for a scene whose depth interval is ``interval``."""
        return _resolved(self, interval, "max_distance")


@dataclass(frozen=True)
class Inference:
    """HRR: ``image_set="hr"`` (or a larger ``image_size``) with more levels; LRI: the training images.

    ``n_levels=None`` adds ``round(log2(inference width / training width))`` levels to the
    network's training levels (2 at 160x128 -> 5 at 1600x1200, as the paper). ``light=None``
    uses the first test light of the data.
    """

    image_set: str = "hr"
    image_size: Sequence[int] | None = None
    n_levels: int | None = None
    n_src_views: int = 4
    light: int | None = None
    # conv_autocast while inferring (null: the model's own; "auto": bf16 where the CPU has it natively)
    autocast: str | None = None
    # processes loading the images while the network runs (null: models.batch.loader_workers, none on the CPU);
    # not a parameter of the stage's results
    num_workers: int | None = None


@dataclass(frozen=True)
class Fusion:
    """Options of the fusion stage: normals from ``knn`` neighbours; optional voxel averaging
    (``voxel_size``, in ``unit``: the views are then read one at a time, the memory is one view and the voxels)."""

    knn: int = 20
    voxel_size: float | None = None
    unit: str = "scene"  # voxel_size's: "scene" or "interval" (the scene's depth interval, resolved per scene)

    def __post_init__(self) -> None:
        check_unit(self.unit, "fusion unit")
        if self.voxel_size is not None and self.voxel_size < 0:
            raise ValueError(f"voxel_size must be positive, or 0 or null (off), got {self.voxel_size}")

    def for_scene(self, interval: float) -> Self:
        """These options with ``voxel_size`` in scene units, for a scene whose depth interval is ``interval``."""
        return _resolved(self, interval, "voxel_size")


@dataclass(frozen=True)
class MeshLabelsParams:
    """The paper's labels (MLF): the filtered depths fused, meshed by Screened Poisson and the mesh ray-cast
    into every view. With ``spread`` each label carries a spread (scene units): the filtered depth's and the
    mesh's distance from it where a filtered depth lies under the label, ``unchecked_spread`` (in ``unit``)
    elsewhere."""

    spread: bool = False
    unchecked_spread: float | None = None
    unit: str = "scene"  # unchecked_spread's: "scene" or "interval" (the scene's depth interval, resolved per scene)
    # no label within this many pixels of a depth edge of the label itself (a neighbour more than 2 % nearer or
    # farther, or without a label), where the mesh blends the two sides of an occlusion (None: off, the paper's)
    edge_margin: int | None = None
    # no label farther than this many pixels (chessboard, at the label's size) from a pixel of the view's own
    # filtered depths: the surface Poisson spans over a hole is the smoothest, so on a convex object it lies inside
    # the object, behind the truth (None: off, the paper's)
    support_px: int | None = None

    def __post_init__(self) -> None:
        check_unit(self.unit, "labels unit")
        for name in ("edge_margin", "support_px"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name} is a number of pixels >= 0 (or null: off), got {value}")
        if self.spread and (self.unchecked_spread is None or not self.unchecked_spread > 0):
            raise ValueError(
                f"mesh labels with a spread need unchecked_spread > 0 (unit: {self.unit}), got {self.unchecked_spread}"
            )

    def for_scene(self, interval: float) -> Self:
        """These parameters with ``unchecked_spread`` in scene units, for a scene of depth interval ``interval``."""
        return _resolved(self, interval, "unchecked_spread")


@dataclass(frozen=True)
class ConsistencyLabelsParams:
    """Labels without a mesh: each view's cross-view-checked (filtered) depths at the training size, as
    KD-MVS's; with ``spread``, each with the agreeing views' standard deviation (KD-MVS's soft labels)."""

    spread: bool = False


def _check_matching(window: int, n_src_views: int, image_set: str) -> None:
    """The ZNCC matching's values that the labels' shift and check share."""
    if window < 3 or window % 2 == 0:
        raise ValueError(f"window must be an odd number of pixels >= 3, got {window}")
    if n_src_views < 1:
        raise ValueError(f"n_src_views must be >= 1, got {n_src_views}")
    if image_set not in ("hr", "train"):
        raise ValueError(f"image_set must be 'hr' or 'train', got {image_set!r}")


@dataclass(frozen=True)
class LabelShiftParams:
    """A round's labels moved along each view's optical axis by the one depth shift per scene that the
    photographs agree with best (see :mod:`mvsself.recon.shift`): the search runs over +-``max_shift``
    depth intervals of the scene's cameras (the cam files' plane step) in ``2 * steps + 1`` shifts, each
    scored by the zero-mean normalised cross-correlation of ``window`` x ``window`` patches between every
    labelled pixel's reference image and its best ``n_src_views`` sources, on the ``image_set`` images
    (``hr`` or ``train``) under the round's light."""

    max_shift: float = 1.0
    steps: int = 16
    window: int = 5
    n_src_views: int = 4
    image_set: str = "hr"

    def __post_init__(self) -> None:
        if not self.max_shift > 0:
            raise ValueError(f"max_shift must be positive (depth intervals), got {self.max_shift}")
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1 (shifts on each side of 0), got {self.steps}")
        _check_matching(self.window, self.n_src_views, self.image_set)


@dataclass(frozen=True)
class LabelCheckParams:
    """Each label dropped where the photographs prefer another depth along its ray (see
    :mod:`mvsself.recon.photo_check`): over depths that move its projection into the sources by up to +-``search``
    pixels (of the ``image_set`` images, on average over the sources) in ``2 * steps + 1`` depths, the lowest
    matching cost (1 - ZNCC of ``window`` x ``window`` patches with the best ``n_src_views`` sources) lies more than
    ``tolerance`` pixels from the label and below the label's own cost by more than ``min_gap``. A label the
    photographs cannot judge (a flat cost, no source seeing its patch) stays."""

    search: float = 1.0
    steps: int = 8
    tolerance: float = 0.25
    min_gap: float = 0.01
    window: int = 5
    n_src_views: int = 4
    image_set: str = "hr"

    def __post_init__(self) -> None:
        if not self.search > 0:
            raise ValueError(f"search must be positive (pixels), got {self.search}")
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1 (depths on each side of the label), got {self.steps}")
        if not 0 <= self.tolerance < self.search:
            raise ValueError(f"tolerance must be >= 0 and below search ({self.search} px), got {self.tolerance}")
        if self.min_gap < 0:
            raise ValueError(f"min_gap must be >= 0 (of 1 - ZNCC), got {self.min_gap}")
        _check_matching(self.window, self.n_src_views, self.image_set)


@dataclass
class GeneratorConfig:
    """Every size and knob of the synthetic data (scene units are DTU-like millimetres)."""

    seed: int = 0
    train_scans: list[int] = field(default_factory=lambda: [1, 2, 3])
    val_scans: list[int] = field(default_factory=lambda: [4])
    test_scans: list[int] = field(default_factory=lambda: [5])
    n_views: int = 25
    image_size: tuple[int, int] = (160, 128)  # training resolution (width, height)
    hr_factor: int = 2  # high-resolution images are this many times larger
    supersample: int = 1  # rays per high-resolution pixel along each axis (anti-aliasing)
    n_lights: int = 7
    test_light: int = 3  # the lighting written to the test layout
    n_pair_sources: int = 10
    fov_deg: float = 35.0  # horizontal field of view
    distance: float = 600.0  # camera distance to the target
    elevation_deg: tuple[float, float] = (30.0, 65.0)
    azimuth_span_deg: float = 100.0
    position_jitter: float = 0.03
    ground_size: float = 500.0
    ground_thickness: float = 10.0
    object_radius: float = 170.0  # objects stand inside this disc
    n_objects: tuple[int, int] = (3, 5)
    object_size: tuple[float, float] = (40.0, 100.0)
    max_height: float = 150.0
    texture_scale: tuple[float, float] = (4.0, 16.0)
    weak_texture_fraction: float = 0.25  # share of objects that are almost uniform (the paper's limitation)
    weak_contrast: float = 0.03
    specular: float = 0.35  # max Blinn-Phong weight: view-dependent appearance
    noise_std: float = 0.01  # sensor noise, in [0, 1] intensity
    gt_point_spacing: float = 1.0  # voxel size of the evaluation point cloud
    obs_mask_resolution: float = 4.0
    # photographs laid on every surface instead of the noise (files, or names in data/synthetic/photos/): a scene
    # that no procedurally textured training scan resembles (the unseen test scene); world units a photo pixel
    texture_photos: list[str] = field(default_factory=list)
    photo_texture_scale: tuple[float, float] = (0.6, 1.5)

    def __post_init__(self) -> None:
        self.image_size = tuple(int(x) for x in self.image_size)
        self.texture_photos = [str(p) for p in self.texture_photos]
        for name in ("elevation_deg", "n_objects", "object_size", "texture_scale", "photo_texture_scale"):
            setattr(self, name, tuple(getattr(self, name)))
        self.train_scans, self.val_scans, self.test_scans = (
            [int(s) for s in x] for x in (self.train_scans, self.val_scans, self.test_scans)
        )
        scans = self.all_scans
        if len(set(scans)) != len(scans):
            raise ValueError(f"synthetic scan numbers must be distinct across splits, got {scans}")
        if self.n_views < 2 or self.n_pair_sources >= self.n_views:
            raise ValueError(
                f"need n_views >= 2 and n_pair_sources < n_views, got {self.n_views}, {self.n_pair_sources}"
            )
        if self.hr_factor < 1 or self.supersample < 1 or min(self.image_size) < 8:
            raise ValueError("hr_factor and supersample must be >= 1 and image sides >= 8 pixels")
        if not 0 <= self.test_light < self.n_lights:
            raise ValueError(f"test_light {self.test_light} is not one of the {self.n_lights} lights")

    @property
    def all_scans(self) -> list[int]:
        return [*self.train_scans, *self.val_scans, *self.test_scans]

    @property
    def hr_size(self) -> tuple[int, int]:
        return self.image_size[0] * self.hr_factor, self.image_size[1] * self.hr_factor

    def fingerprint(self) -> str:
        blob = json.dumps({"format": FORMAT_VERSION, **asdict(self)}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]
