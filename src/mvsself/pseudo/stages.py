"""The stages of a pseudo-label round, each from files to files (paper sec. 3.3, Algorithm 1).

infer (HRR or LRI) -> filter (r_max, n_min) -> fuse (world points) -> surface (Screened
Poisson) -> labels (ray-cast into every view at training resolution). Each stage is a
:class:`~mvsself.pseudo.runner.Stage` over the files of a :class:`~mvsself.pseudo.layout.RoundLayout`,
run by :func:`~mvsself.pseudo.runner.run_stage`; every item's files are written atomically, so a
killed round resumes where it stopped.

A length given in the scene's depth intervals (a part's ``unit: interval``: the filter's ``r_max``, the fusion's
voxel, the surface's ``max_distance``, the labels' ``unchecked_spread`` and quality thresholds) is turned into
scene units for each scene as its stage runs (``Scene.depth_interval``), so a scene in any units gets the
same labels in its units.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from enum import StrEnum
from pathlib import Path
from typing import ClassVar, Protocol

import numpy as np
import scipy.ndimage
import torch

from mvsself.data.dataset import MVSDataset, pseudo_label_path, pseudo_spread_path, view_image
from mvsself.data.transforms import resize_depth, resize_image, resize_spread
from mvsself.eval.depth_metrics import named_as_given, threshold_scale
from mvsself.eval.label_metrics import LabelledView, label_quality
from mvsself.eval.regions import EDGE_JUMP, depth_edges
from mvsself.io import (
    atomic_write,
    ply_vertex_count,
    read_cam_file,
    read_image,
    read_pfm,
    read_ply,
    write_cam_file,
    write_pfm,
    write_ply,
)
from mvsself.models.batch import predict_views
from mvsself.params import Fusion, Inference, check_unit, in_scene_units, scene_interval
from mvsself.pseudo.layout import RoundLayout
from mvsself.pseudo.runner import Stage, unwritten
from mvsself.recon.filter import DepthMaps, FusedView, Pairs
from mvsself.recon.fuse import fuse_points, view_points
from mvsself.recon.meshes import read_mesh, write_mesh
from mvsself.recon.photo_check import PhotometricCheck
from mvsself.recon.render import RaycastScene
from mvsself.recon.shift import PhotometricShift, ShiftEstimate, gray_images
from mvsself.recon.surface import EmptyCloudError, PoissonSurface
from mvsself.types import Camera, Scene

log = logging.getLogger(__name__)


class DepthFilter(Protocol):
    """What the filter stage asks of its filter (:class:`~mvsself.recon.filter.ConsistencyFilter`, :class:`KeepAll`);
    ``dataclasses.asdict`` of it is the stage's manifest parameters."""

    unique: bool

    def neighbours(self, pairs: Pairs, view: int, available) -> list[int]: ...

    def for_scene(self, interval: float) -> DepthFilter: ...

    def fuse_scene(
        self, maps: DepthMaps, pairs: Pairs, device: torch.device | str = "cpu", views: Sequence[int] | None = None
    ) -> dict[int, FusedView]: ...


@dataclass(frozen=True)
class KeepAll:
    """Filtering off: every inferred depth above 0 is kept as it is, whatever the other views say."""

    # the one field: asdict gives {"off": True}, the manifest parameters of every round made with filtering off
    off: bool = True
    unique: ClassVar[bool] = False

    def neighbours(self, pairs: Pairs, view: int, available) -> list[int]:
        return []

    def for_scene(self, interval: float) -> KeepAll:
        return self

    def fuse_scene(
        self, maps: DepthMaps, pairs: Pairs, device: torch.device | str = "cpu", views: Sequence[int] | None = None
    ) -> dict[int, FusedView]:
        kept = {v: maps[v][0] > 0 for v in sorted(maps if views is None else views)}
        return {v: FusedView(np.where(keep, maps[v][0], 0).astype(np.float32), keep) for v, keep in kept.items()}


class LabelSource(StrEnum):
    """Where a scene's labels come from."""

    MESH = "mesh"  # its surface ray-cast into each view (no surface or outside the depth range: no label)
    FILTERED = "filtered"  # without MLF: its filtered depths resampled to the training size
    PREVIOUS = "previous"  # MLF found no surface: the previous round's labels, else none


Photographs = tuple[dict[int, np.ndarray], dict[int, Camera]]  # view -> (H, W, 3) image in [0, 1]; its camera


def scene_photographs(scene: Scene, views, image_set: str, light: int, part: str = "shift") -> Photographs:
    """The ``image_set`` image of each of ``views`` of ``scene`` under ``light`` and its camera for the image's
    size; a view without one is named, with the way out of ``pseudo.<part>``, the part that reads them."""
    images, cameras = {}, {}
    for v in views:
        view = scene.views[v]
        files = view.image_files(image_set)
        if light not in files:
            raise FileNotFoundError(
                f"{scene.name} view {v}: no {image_set!r} image under light {light} for pseudo.{part} "
                f"(its lights: {sorted(files)}): set pseudo.{part}.image_set=train or pseudo/{part}=none"
            )
        images[v], cameras[v] = view_image(view, light, image_set)
    return images, cameras


def scene_shift(
    shift: PhotometricShift,
    scene: Scene,
    depths: dict[int, np.ndarray],
    light: int,
    device: torch.device | str = "cpu",
    photographs: Photographs | None = None,
) -> ShiftEstimate:
    """The photometric shift of ``depths`` (view -> depth map of ``scene``, 0 = none), searched on the scene's
    ``shift.image_set`` images under ``light`` (``photographs``, read here when not given) over its depth interval;
    no ground truth is read."""
    images, cameras = photographs or scene_photographs(scene, depths, shift.image_set, light)
    interval = scene_interval(scene.views[v].camera for v in depths)
    return shift.estimate(depths, images, cameras, scene.pairs, interval, device)


def for_scene(part, scene: Scene):
    """``part`` (a filter, fusion or surface) with its lengths in ``scene``'s own units: as it is where they
    are given in scene units, else resolved by the scene's depth interval."""
    if getattr(part, "unit", "scene") == "scene":
        return part
    return part.for_scene(scene.depth_interval)


def manifest_params(part) -> dict:
    """A part's fields as a stage's manifest parameters: ``unit`` only where it is not the default "scene", so
    the rounds made before lengths had units keep their fingerprints."""
    params = asdict(part)
    if params.get("unit") == "scene":
        del params["unit"]
    return params


def weights_fingerprint(net: torch.nn.Module) -> str:
    digest = hashlib.sha256()
    for name, tensor in sorted(net.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class InferStage(Stage[int, None]):
    """The network's depth, confidence and camera for every reference view of ``dataset`` (HRR or LRI)."""

    name: ClassVar[str] = RoundLayout.INFER
    folder: ClassVar[str] = RoundLayout.INFER
    unit: ClassVar[str] = "views"

    layout: RoundLayout
    net: torch.nn.Module
    dataset: MVSDataset  # the training views at the inference size, one light
    inference: Inference
    light: int
    n_levels: int

    def params(self) -> dict:
        params = {k: v for k, v in asdict(self.inference).items() if k != "num_workers"}
        return {**params, "light": self.light, "n_levels": self.n_levels}

    def inputs(self) -> dict:
        return {"weights": weights_fingerprint(self.net), "scenes": [s.name for s in self.dataset.scenes]}

    def items(self) -> list[int]:
        return list(range(len(self.dataset)))

    def outputs(self, item: int) -> list[Path]:
        key = self.dataset.keys[item]
        return list(self.layout.inferred(self.dataset.scenes[key.scene].name, key.ref_view))

    def run(self, items: Sequence[int]) -> Iterator[None]:
        workers = self.inference.num_workers
        predictions = predict_views(
            self.net, self.dataset, items, self.n_levels, self.inference.autocast, progress=False, num_workers=workers
        )
        for sample, out in predictions:
            scene, view = sample["scene"], int(sample["view_ids"][0])
            if not torch.isfinite(out.depth).all():
                raise FloatingPointError(
                    f"{scene} view {view}: the network gave non-finite depths; no pseudo label is written from them"
                )
            height, width = out.depth.shape[-2:]
            depth_min, depth_max = float(sample["depth_min"]), float(sample["depth_max"])
            K, cam_T_world = sample["intrinsics"][0].double().numpy(), sample["extrinsics"][0].double().numpy()
            camera = Camera(K, cam_T_world, depth_min, (depth_max - depth_min) / 192, 192, depth_max, (width, height))
            files = self.layout.inferred(scene, view)
            write_cam_file(files.camera, camera)
            write_pfm(files.confidence, out.confidence[0].float().cpu().numpy())
            write_pfm(files.depth, out.depth[0].float().cpu().numpy())  # last: its presence marks the view done
            yield None

    def summarise(self, results: list[None]) -> dict:
        return {"views": len(self.items()), "inferred": len(results)}


@dataclass(frozen=True, eq=False)
class FilterStage(Stage[tuple[int, int | None], None]):
    """Multi-view consistency: each depth kept (and averaged) where enough neighbours agree. An item is
    ``(scene index, view)``, or ``(scene index, None)`` for a whole scene when a view depends on those
    before it (``consistency.unique``: the scene is fused in view order)."""

    name: ClassVar[str] = RoundLayout.FILTER
    folder: ClassVar[str] = RoundLayout.FILTER
    unit: ClassVar[str] = "views"

    layout: RoundLayout
    scenes: list[Scene]
    consistency: DepthFilter
    device: torch.device
    infer: InferStage
    spread: bool = False  # also the kept depths' spread (for labels that carry one)

    def params(self) -> dict:
        # a key only when on: the rounds made before spreads existed keep their fingerprints
        return {**manifest_params(self.consistency), **({"spread": True} if self.spread else {})}

    def inputs(self) -> dict:
        return {"infer": self.infer.fingerprint}

    def items(self) -> list[tuple[int, int | None]]:
        if self.consistency.unique:
            return [(i, None) for i in range(len(self.scenes))]
        return [(i, v) for i, scene in enumerate(self.scenes) for v in sorted(scene.pairs)]

    def outputs(self, item: tuple[int, int | None]) -> list[Path]:
        i, view = item
        scene = self.scenes[i]
        return [path for v in (sorted(scene.pairs) if view is None else [view]) for path in self._files(scene, v)]

    def _files(self, scene: Scene, view: int) -> list[Path]:
        """One view's files, the depth last: its presence marks the view done."""
        spread = [self.layout.filtered_spread(scene.name, view)] if self.spread else []
        return [*spread, self.layout.filtered(scene.name, view)]

    def run(self, items: Sequence[tuple[int, int | None]]) -> Iterator[None]:
        """A scene's items together: its maps and their neighbours' are read once."""
        for i, group in itertools.groupby(items, key=lambda item: item[0]):
            group = list(group)
            self._filter(self.scenes[i], [v for _, v in group if v is not None])
            yield from (None for _ in group)

    def _filter(self, scene: Scene, views: list[int]) -> None:
        """``views`` of ``scene`` from the inferred maps of those views and of their neighbours only: a view's
        result is the same whichever others are filtered with it -- except with ``unique``, where the whole
        scene is fused in view order and its files not yet written are written."""
        every = sorted(scene.pairs)
        unique = self.consistency.unique
        todo = [v for v in every if unwritten(self._files(scene, v))] if unique else views
        needed = set(every if unique else todo)
        for v in list(needed):
            needed.update(self.consistency.neighbours(scene.pairs, v, every))
        maps = {}
        for v in sorted(needed):
            files = self.layout.inferred(scene.name, v)
            depth, confidence, camera = read_pfm(files.depth), read_pfm(files.confidence), read_cam_file(files.camera)
            maps[v] = (depth, camera.K, camera.cam_T_world, confidence)
        check = for_scene(self.consistency, scene)
        fused = check.fuse_scene(maps, scene.pairs, self.device, every if unique else todo)
        for v in todo:
            if self.spread:
                write_pfm(self.layout.filtered_spread(scene.name, v), fused[v].spread)
            write_pfm(self.layout.filtered(scene.name, v), fused[v].depth)

    def summarise(self, results: list[None]) -> dict:
        kept = pixels = 0
        for scene in self.scenes:
            for v in sorted(scene.pairs):
                depth = read_pfm(self.layout.filtered(scene.name, v))
                kept, pixels = kept + int((depth > 0).sum()), pixels + depth.size
        return {"kept_fraction": kept / max(pixels, 1)}


@dataclass(frozen=True, eq=False)
class FuseStage(Stage[Scene, None]):
    """One world cloud per scene from its filtered depths, coloured by its images (MLF's input)."""

    name: ClassVar[str] = RoundLayout.FUSE
    folder: ClassVar[str] = RoundLayout.FUSE
    unit: ClassVar[str] = "scenes"

    layout: RoundLayout
    scenes: list[Scene]
    fusion: Fusion
    image_set: str  # the images the depths were inferred from, for the colours
    light: int
    filter: FilterStage

    def params(self) -> dict:
        return manifest_params(self.fusion)

    def inputs(self) -> dict:
        return {"filter": self.filter.fingerprint}

    def items(self) -> list[Scene]:
        return self.scenes

    def outputs(self, scene: Scene) -> list[Path]:
        return [self.layout.cloud(scene.name)]

    def run_item(self, scene: Scene) -> None:
        fusion = for_scene(self.fusion, scene)

        def views():
            for v in sorted(scene.pairs):
                depth = read_pfm(self.layout.filtered(scene.name, v))
                camera = read_cam_file(self.layout.inferred(scene.name, v).camera)
                images = scene.views[v].image_files(self.image_set)
                image = resize_image(read_image(images[self.light]), (depth.shape[1], depth.shape[0]))
                yield view_points(depth, depth > 0, camera.K, camera.cam_T_world, image)

        write_ply(self.layout.cloud(scene.name), fuse_points(views, knn=fusion.knn, voxel_size=fusion.voxel_size))

    def summarise(self, results: list[None]) -> dict:
        return {"points": sum(ply_vertex_count(self.layout.cloud(scene.name)) for scene in self.scenes)}


@dataclass(frozen=True, eq=False)
class SurfaceStage(Stage[Scene, dict]):
    """Screened Poisson per scene; a scene whose cloud is too small is skipped (it keeps its labels)."""

    name: ClassVar[str] = RoundLayout.SURFACE
    folder: ClassVar[str] = RoundLayout.SURFACE
    unit: ClassVar[str] = "scenes"

    layout: RoundLayout
    scenes: list[Scene]
    surface: PoissonSurface
    fuse: FuseStage

    def params(self) -> dict:
        return manifest_params(self.surface)

    def inputs(self) -> dict:
        return {"fuse": self.fuse.fingerprint}

    def items(self) -> list[Scene]:
        return self.scenes

    def outputs(self, scene: Scene) -> list[Path]:
        return [self.layout.mesh(scene.name)]

    def run_item(self, scene: Scene) -> dict:
        """``{}``, or ``{scene name: why}`` for a skipped scene (no mesh: it is tried again on a rerun)."""
        try:
            mesh = for_scene(self.surface, scene)(read_ply(self.layout.cloud(scene.name)))
        except EmptyCloudError as error:
            log.warning("%s: no surface (%s); this scene keeps its previous labels", scene.name, error)
            return {scene.name: str(error)}
        write_mesh(self.layout.mesh(scene.name), mesh)
        return {}

    def summarise(self, results: list[dict]) -> dict:
        skipped = {name: why for result in results for name, why in result.items()}
        return {"skipped": {s.name: skipped[s.name] for s in self.scenes if s.name in skipped}}


@dataclass(frozen=True, eq=False)
class LabelStage(Stage[Scene, None]):
    """The labels at the training size of every view (:class:`LabelSource`), and their quality against
    ground truth where it exists.

    With ``spread`` each label has a spread too (scene units): a filtered depth's is the agreeing views'
    standard deviation (:class:`~mvsself.recon.filter.FusedView`); a surface's, where a filtered depth lies
    under it, that spread and the surface's distance from the depth added in quadrature, and
    ``unchecked_spread`` (in ``spread_unit``) where none does (the surface bridges a hole there, no view has
    checked it). The quality ``thresholds`` are in ``thresholds_unit``: with "interval", the depth interval of
    all the round's cameras (their median; one scene's own for a round of one scene), the metrics named by the
    thresholds as given.
    """

    name: ClassVar[str] = "render"
    folder: ClassVar[str] = RoundLayout.LABELS
    unit: ClassVar[str] = "scenes"

    layout: RoundLayout
    scenes: list[Scene]
    cameras: dict[str, dict[int, Camera]]  # the training cameras (the labels' size) per scene
    training_size: tuple[int, int] | None
    previous_labels: Path | None  # the labels a scene without surface keeps
    upstream: SurfaceStage | FilterStage  # MLF: the surfaces; without: the filtered depths
    thresholds: tuple[float, ...]  # of the label quality
    spread: bool = False
    unchecked_spread: float | None = None
    shift: PhotometricShift | None = None  # each scene's labels moved by the shift its photographs prefer
    light: int | None = None  # the images the shift is chosen on (the round's light)
    edge_margin: int | None = None  # no label within this many pixels of the label's own depth edges (None: off)
    support_px: int | None = None  # no mesh label farther than this from the view's filtered depths (None: off)
    check: PhotometricCheck | None = None  # no label where the photographs prefer another depth (None: off)
    device: torch.device | str = "cpu"
    spread_unit: str = "scene"  # unchecked_spread's: "scene" or "interval"
    thresholds_unit: str = "scene"  # the quality thresholds': "scene" or "interval"

    def __post_init__(self) -> None:
        check_unit(self.spread_unit, "unchecked_spread's unit")
        check_unit(self.thresholds_unit, "the label thresholds' unit")
        if self.shift is not None and self.light is None:
            raise ValueError("labels with a photometric shift need the round's light (LabelStage(light=...))")
        if self.check is not None and self.light is None:
            raise ValueError("labels with a photometric check need the round's light (LabelStage(light=...))")
        if self.spread and not self.filter.spread:
            raise ValueError("labels with a spread need the filter stage to write spreads (FilterStage(spread=True))")
        if self.spread and self.mlf and self.unchecked_spread is None:
            raise ValueError("surface labels with a spread need unchecked_spread (where no view checked them)")

    @property
    def mlf(self) -> bool:
        return isinstance(self.upstream, SurfaceStage)

    @property
    def filter(self) -> FilterStage:
        return self.upstream.fuse.filter if isinstance(self.upstream, SurfaceStage) else self.upstream

    def params(self) -> dict:
        spread = {"spread": True, "unchecked_spread": self.unchecked_spread} if self.spread else {}
        if self.spread and self.spread_unit != "scene":  # a key only when not the default: older rounds' fingerprints
            spread["unit"] = self.spread_unit
        shift = {"shift": {**asdict(self.shift), "light": self.light}} if self.shift is not None else {}
        # each only when set: older rounds' fingerprints stay
        edges = {"edge_margin": self.edge_margin} if self.edge_margin is not None else {}
        support = {"support_px": self.support_px} if self.support_px is not None else {}
        check = {"check": asdict(self.check)} if self.check is not None else {}
        return {"mlf": self.mlf, "training_size": self.training_size, **spread, **shift, **edges, **support, **check}

    def inputs(self) -> dict:
        return {self.upstream.folder: self.upstream.fingerprint, "previous": str(self.previous_labels)}

    def items(self) -> list[Scene]:
        return self.scenes

    def outputs(self, scene: Scene) -> list[Path]:
        shifted = self.shift is not None and self.source(scene) is not LabelSource.PREVIOUS
        shift = [self.layout.label_shift(scene.name)] if shifted else []
        return shift + [path for v in sorted(scene.pairs) for path in self._files(scene.name, v)]

    def _files(self, scene: str, view: int) -> list[Path]:
        """One view's files, the label last: its presence marks the view done."""
        return [*([self.layout.label_spread(scene, view)] if self.spread else []), self.layout.label(scene, view)]

    def source(self, scene: Scene) -> LabelSource:
        if not self.mlf:
            return LabelSource.FILTERED
        return LabelSource.MESH if self.layout.mesh(scene.name).is_file() else LabelSource.PREVIOUS

    def run_item(self, scene: Scene) -> None:
        source = self.source(scene)
        raycaster = RaycastScene([read_mesh(self.layout.mesh(scene.name))]) if source is LabelSource.MESH else None
        todo = [v for v in sorted(scene.pairs) if unwritten(self._files(scene.name, v))]
        if source is LabelSource.PREVIOUS:  # kept as they are: shifted (or not) in their own round
            for v in todo:
                camera = self.cameras[scene.name][v]
                self._keep_previous(scene.name, v, camera.image_size[::-1])
            return
        # the shift needs every view's label, so with a shift all are made before any is written
        made = sorted(scene.pairs) if self.shift is not None else todo
        labels = {v: self._without_edges(self._made(scene.name, v, source, raycaster)) for v in made}
        read: dict[str, Photographs] = {}  # each image set read once, for the shift and the check alike
        delta = self._scene_shift(scene, labels, read) if self.shift is not None else 0.0
        gray = self._check_images(scene, read) if self.check is not None and todo else None
        dropped = labelled = 0
        for v in todo:
            label = labels[v]
            shifted = np.where(label > 0, label + np.float32(delta), 0) if delta else label
            if gray is not None:
                contradicted = self._contradicted(scene, v, shifted, *gray)
                dropped, labelled = dropped + int(contradicted.sum()), labelled + int((shifted > 0).sum())
                label, shifted = (np.where(contradicted, np.float32(0), x) for x in (label, shifted))
            if self.spread:
                write_pfm(self.layout.label_spread(scene.name, v), self._spread(scene.name, v, label))
            write_pfm(self.layout.label(scene.name, v), shifted.astype(np.float32))
        if gray is not None:
            share = 100 * dropped / max(labelled, 1)
            log.info("%s: the photographs contradict %.1f %% of the labels (dropped)", scene.name, share)

    def _made(self, scene: str, view: int, source: LabelSource, raycaster: RaycastScene | None) -> np.ndarray:
        """View ``view``'s label before any shift: the mesh ray-cast (within ``support_px`` of the view's filtered
        depths, where set), or the filtered depths resampled."""
        camera = self.cameras[scene][view]
        width, height = camera.image_size
        filtered = self.layout.filtered(scene, view)
        if source is not LabelSource.MESH:
            return resize_depth(read_pfm(filtered), (width, height))
        depth_range = (camera.depth_min, camera.depth_max())
        label = raycaster.render_depth(camera.K, camera.cam_T_world, width, height, depth_range)
        if self.support_px is None:
            return label
        supported = resize_depth(read_pfm(filtered), (width, height)) > 0
        if self.support_px > 0:
            supported = scipy.ndimage.binary_dilation(supported, np.ones((3, 3), bool), iterations=self.support_px)
        return np.where(supported, label, np.float32(0)).astype(np.float32)

    def _photographs(self, scene: Scene, part: str, read: dict[str, Photographs]) -> Photographs:
        """Every view's ``pseudo.<part>.image_set`` image under the round's light and its camera, read once per
        image set (``read``: the sets read so far for this scene)."""
        image_set = getattr(self, part).image_set
        if image_set not in read:
            read[image_set] = scene_photographs(scene, sorted(scene.views), image_set, self.light, part)
        return read[image_set]

    def _check_images(self, scene: Scene, read: dict[str, Photographs]) -> tuple[dict[int, torch.Tensor], dict]:
        """Every view's gray image for the photometric check, and its camera."""
        images, cameras = self._photographs(scene, "check", read)
        return gray_images(images, self.device), cameras

    def _contradicted(self, scene: Scene, view: int, label: np.ndarray, gray: dict, cameras: dict) -> np.ndarray:
        """Where the photographs prefer another depth than ``label`` (the view's label as it is written)."""
        sources = [s for s, _ in scene.pairs.get(view, [])]
        return self.check.contradicted(label, view, gray, cameras, sources, self.device)

    def _without_edges(self, label: np.ndarray) -> np.ndarray:
        """``label`` without the pixels within ``edge_margin`` of its own depth edges (as it is when off)."""
        if self.edge_margin is None:
            return label
        return np.where(depth_edges(label, self.edge_margin, EDGE_JUMP), np.float32(0), label).astype(np.float32)

    def _scene_shift(self, scene: Scene, labels: dict[int, np.ndarray], read: dict[str, Photographs]) -> float:
        """The scene's shift: read back when a stopped run chose it already, else chosen and written first."""
        path = self.layout.label_shift(scene.name)
        if path.is_file():
            return float(json.loads(path.read_text())["shift"])
        images, cameras = self._photographs(scene, "shift", read)
        photographs = {v: images[v] for v in labels}, {v: cameras[v] for v in labels}
        estimate = scene_shift(self.shift, scene, labels, self.light, self.device, photographs)
        if estimate.at_edge:
            log.warning(
                "%s: the labels' photometric cost is lowest at the end of the search (shift %+.3f); "
                "widen pseudo.shift.max_shift",
                scene.name,
                estimate.shift,
            )
        with atomic_write(path, "w") as f:
            json.dump(estimate.as_dict(), f, indent=1)
        return estimate.shift

    def _spread(self, scene: str, view: int, label: np.ndarray) -> np.ndarray:
        """The spread of ``label`` (training size), from the view's filtered depths and their spreads."""
        size = (label.shape[1], label.shape[0])
        filtered = read_pfm(self.layout.filtered(scene, view))
        checked_depth = resize_depth(filtered, size)
        checked = resize_spread(read_pfm(self.layout.filtered_spread(scene, view)), filtered, size)
        if not self.mlf:
            return checked
        under = (label > 0) & (checked_depth > 0)
        spread = np.where(label > 0, np.float32(self._unchecked_spread(scene)), 0)
        spread[under] = np.hypot(checked[under], label[under] - checked_depth[under])
        return spread.astype(np.float32)

    def _unchecked_spread(self, scene: str) -> float | None:
        """``unchecked_spread`` in the scene units of ``scene``."""
        if self.spread_unit == "scene":
            return self.unchecked_spread
        interval = next(s for s in self.scenes if s.name == scene).depth_interval
        return in_scene_units(self.unchecked_spread, self.spread_unit, interval)

    def _keep_previous(self, scene: str, view: int, shape: tuple[int, int]) -> None:
        """The previous round's label (and spread), else none; a previous label without a spread gets
        ``unchecked_spread``."""
        folder = self.previous_labels
        previous = pseudo_label_path(folder, scene, view) if folder is not None else None
        kept = previous is not None and previous.is_file()
        if self.spread:
            previous_spread = pseudo_spread_path(folder, scene, view) if folder is not None else None
            if previous_spread is not None and previous_spread.is_file():
                spread = read_pfm(previous_spread)
            else:
                labelled = read_pfm(previous) > 0 if kept else np.zeros(shape, bool)
                spread = np.where(labelled, np.float32(self._unchecked_spread(scene) or 0), 0).astype(np.float32)
            write_pfm(self.layout.label_spread(scene, view), spread)
        if kept:
            with atomic_write(self.layout.label(scene, view)) as f:
                f.write(previous.read_bytes())
        else:
            write_pfm(self.layout.label(scene, view), np.zeros(shape, np.float32))

    def _quality(self, views: list[LabelledView]) -> dict[str, float]:
        """:func:`~mvsself.eval.label_metrics.label_quality` at the thresholds in scene units, its entries named
        by the thresholds as given (``within_2``: within 2 depth intervals with ``thresholds_unit`` "interval")."""
        if self.thresholds_unit == "scene" or not self.thresholds:
            return label_quality(views, self.thresholds)
        scale = threshold_scale(self.thresholds_unit, self.scenes)
        resolved = [t * scale for t in self.thresholds]
        return named_as_given(label_quality(views, resolved), resolved, self.thresholds)

    def summarise(self, results: list[None]) -> dict:
        """Over every scene once all are labelled, in one order: the same sums however the work was shared."""
        views = [
            LabelledView(self.layout.label(s.name, v), s.views[v].depth, self.layout.inferred(s.name, v).depth)
            for s in self.scenes
            for v in sorted(s.pairs)
        ]
        sources = {s.name: self.source(s).value for s in self.scenes}
        summary = {"sources": sources, **self._quality(views)}
        if self.shift is not None:
            chosen = {
                s.name: json.loads(self.layout.label_shift(s.name).read_text())["shift"]
                for s in self.scenes
                if self.layout.label_shift(s.name).is_file()
            }
            summary["shifts"] = chosen
            summary["shift_mean"] = float(np.mean(list(chosen.values()))) if chosen else 0.0
        if self.spread:
            spreads = [
                read_pfm(self.layout.label_spread(s.name, v))[read_pfm(self.layout.label(s.name, v)) > 0]
                for s in self.scenes
                for v in sorted(s.pairs)
            ]
            labelled = np.concatenate(spreads)
            summary["spread_median"] = float(np.median(labelled)) if labelled.size else float("nan")
        return summary
