"""A COLMAP sparse model and its photographs -> one scene of the MVSNet test layout.

What :func:`import_colmap` writes into ``out_root/scene/`` (read by ``FolderDataModule``)::

    images/{view:08d}.png     the photograph, undistorted to a pinhole camera, at the chosen size
    cams/{view:08d}_cam.txt   world->camera extrinsics, K for that image (this project's pixel convention),
                              depth_min depth_interval depth_num depth_max from the sparse points
    pair.txt                  each view's best sources by MVSNet's view-selection score
    views.txt                 view -> COLMAP image id and image name (relative to the image folder)
    import.json               the manifest: source model and images, parameters, fingerprint, counts

Views are the registered images in order of their names (view 0 = the first name).

**Pixels.** COLMAP puts the first pixel's centre at (0.5, 0.5), this project at (0, 0): ``K`` loses 0.5
on ``cx`` and ``cy`` (:attr:`~mvsself.io.colmap.ColmapCamera.K`), then follows the resize
(:func:`~mvsself.geometry.cameras.scale_intrinsics`).

**Undistortion.** A camera with distortion (``SIMPLE_RADIAL``, ``RADIAL``, ``OPENCV``, ``FULL_OPENCV``, the
last with OpenCV's rational model) is resampled with ``cv2.initUndistortRectifyMap`` / ``cv2.remap`` to a
pinhole camera of the same size (:func:`undistorted_intrinsics`): the pixel centres on the photograph's four
edges are undistorted, the largest rectangle inside them is taken (the innermost point of each edge), and the
pinhole camera keeps the photograph's pixel aspect and sees exactly that rectangle, so every pixel it has
comes from inside the photograph: no black border. The output's border is then projected back through the
distortion and checked to land inside the photograph (zooming in by 0.1 % steps until it does).

**Depth range.** Per view, the z-depths of the sparse points it observes (in front of it). The
``depth_percentiles`` (1 and 99) drop the tails, where structure from motion leaves its outliers (wrong
matches, points triangulated at small angles). ``depth_margin`` (0.15) widens the range by that share of
its width on both sides, for the surface the points do not sample: they come only from textured parts
matched in other views, so what no other view shares (a view's borders, the far background at grazing
angles) goes unsampled. A margin relative to the range, not to the depth, keeps the planes' spacing within
1.3 times what the points ask for. ``depth_min`` never falls below half the near percentile (in deep scenes
it stays in front of the camera). On six generated scenes (seeds 0-5, 1 % outliers) 1/99 with 0.15 held
>= 99.4 % of every view's true depths at 1.05 to 1.29 times its true range, the misses all at the far end;
a margin of 0.1 left up to 0.97 % out; the points' min and max spanned 1.4 to 6 times the true range.

**Reruns.** Each file is written atomically; a rerun with the same inputs (the model files' contents, the
images' names, sizes and times, the parameters: ``import.json``'s fingerprint) skips the views already
written. A folder holding another import, or other files, is refused unless ``overwrite=True``, which first
removes ``images/``, ``cams/``, ``depths/``, ``masks/``, ``pair.txt``, ``views.txt`` and ``import.json``.

:func:`check_import_inputs` runs every check of the inputs without writing anything (its own code imports
no torch).
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from mvsself.geometry.view_selection import view_selection_scores_sparse
from mvsself.io import MVSFormatError, atomic_write, exclusive_lock, write_cam_file, write_image, write_pair_file
from mvsself.io.colmap import ColmapCamera, ColmapImage, ColmapModel, read_colmap_model
from mvsself.types import Camera

log = logging.getLogger(__name__)

FORMAT = 1  # of the folder this writes
MANIFEST = "import.json"
VIEWS = "views.txt"
_LOCK = ".import.lock"
_OWNED = ("images", "cams", "depths", "masks", "pair.txt", VIEWS, MANIFEST)  # what overwrite=True removes
_MAX_LISTED = 5  # missing image names an error lists
_BORDER_TOL = 1e-6  # pixels: how far outside the photograph the undistorted border may sample (rounding)


@dataclass(frozen=True)
class ImportParams:
    """How a model is imported; sizes in pixels, (width, height)."""

    image_size: tuple[int, int] | None = None  # every view resized to exactly this
    max_side: int | None = None  # else: the longer side at most this, aspect kept (never enlarged); None: as is
    depth_num: int = 192  # depth planes written to the cam files
    depth_percentiles: tuple[float, float] = (1.0, 99.0)  # of each view's sparse z-depths
    depth_margin: float = 0.15  # share of the percentile range added below and above
    min_points: int = 20  # sparse points a view must see for its depth range
    n_sources: int = 10  # source views per reference in pair.txt
    theta0: float = 5.0  # view selection: the best triangulation angle, degrees
    sigma1: float = 1.0  # its Gaussian's width below theta0, degrees
    sigma2: float = 10.0  # and above

    def __post_init__(self) -> None:
        if self.image_size is not None:
            object.__setattr__(self, "image_size", tuple(int(x) for x in self.image_size))
        object.__setattr__(self, "depth_percentiles", tuple(float(x) for x in self.depth_percentiles))
        if self.image_size is not None and self.max_side is not None:
            raise ValueError("give image_size or max_side, not both")
        if self.image_size is not None and (len(self.image_size) != 2 or min(self.image_size) < 8):
            raise ValueError(f"image_size is (width, height), each >= 8 pixels, got {self.image_size}")
        if self.max_side is not None and self.max_side < 8:
            raise ValueError(f"max_side must be >= 8 pixels, got {self.max_side}")
        low, high = self.depth_percentiles if len(self.depth_percentiles) == 2 else (-1.0, -1.0)
        if not 0 <= low < high <= 100:
            raise ValueError(f"depth_percentiles must be (low, high) with 0 <= low < high <= 100, got {low}, {high}")
        if self.depth_margin < 0 or self.depth_num < 1 or self.min_points < 2 or self.n_sources < 1:
            raise ValueError(
                "need depth_margin >= 0, depth_num >= 1, min_points >= 2 and n_sources >= 1, got "
                f"{self.depth_margin}, {self.depth_num}, {self.min_points}, {self.n_sources}"
            )
        if not (self.sigma1 > 0 and self.sigma2 > 0):
            raise ValueError(f"sigma1 and sigma2 must be positive, got {self.sigma1}, {self.sigma2}")


@dataclass(frozen=True)
class ImportSummary:
    """What an import did."""

    scene_dir: Path
    n_views: int
    n_written: int  # views written by this call
    n_skipped: int  # views already written by an earlier call with the same inputs
    n_undistorted: int  # views whose camera had distortion
    n_points: int  # sparse points of the model
    image_size: tuple[int, int]  # (width, height) of every written image
    depth_ranges: dict[int, tuple[float, float]] = field(repr=False, default_factory=dict)  # view -> (min, max)


@dataclass(frozen=True, eq=False)
class _Plan:
    """Everything checked and decided before the first write."""

    model: ColmapModel
    scene_dir: Path
    views: list[ColmapImage]  # in view order (by name)
    image_paths: list[Path]
    size: tuple[int, int]  # output (width, height), shared by every view
    intrinsics: dict[int, np.ndarray]  # camera id -> K of its undistorted image, at the camera's own size
    depth_ranges: np.ndarray  # (V, 2) depth_min, depth_max
    fingerprint: str
    source: dict


def check_import_inputs(
    model_dir: str | Path,
    image_dir: str | Path,
    out_root: str | Path,
    scene: str,
    params: ImportParams | None = None,
    overwrite: bool = False,
) -> None:
    """Every check :func:`import_colmap` makes before writing, writing nothing: the model reads, has >= 3
    registered images, all of them in ``image_dir`` at their cameras' sizes, every camera undistorts, at least 3
    views see ``params.min_points`` sparse points (the others are left out, named in the log), the views share
    one output size, and ``out_root/scene`` is new,
    this same import (resumed) or ``overwrite`` is set. Raises ``MVSFormatError`` / ``FileExistsError``."""
    _plan(model_dir, image_dir, out_root, scene, params or ImportParams(), overwrite)


def import_colmap(
    model_dir: str | Path,
    image_dir: str | Path,
    out_root: str | Path,
    scene: str,
    params: ImportParams | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> ImportSummary:
    """Write the COLMAP model in ``model_dir`` (text or binary) with the photographs in ``image_dir`` as the
    test-layout scene ``out_root/scene`` (see the module docstring); resumes a killed import of the same inputs."""
    params = params or ImportParams()
    plan = _plan(model_dir, image_dir, out_root, scene, params, overwrite)
    scene_dir = plan.scene_dir
    with exclusive_lock(scene_dir / _LOCK, f"importing into {scene_dir}"):
        state = _output_state(scene_dir, plan.fingerprint, overwrite)
        if state == "overwrite":
            _remove_owned(scene_dir)
        _write_manifest(plan, params, complete=False)
        written = undistorted = 0
        maps: dict[int, tuple[np.ndarray, np.ndarray] | None] = {}
        bar = tqdm(total=len(plan.views), desc=f"importing {scene}", unit="view", disable=not progress)
        for v, (image, path) in enumerate(zip(plan.views, plan.image_paths, strict=True)):
            camera = plan.model.cameras[image.camera_id]
            undistorted += camera.is_distorted
            image_file, cam_file = scene_dir / "images" / f"{v:08d}.png", scene_dir / "cams" / f"{v:08d}_cam.txt"
            if not (image_file.is_file() and cam_file.is_file()):
                K = plan.intrinsics[camera.camera_id]
                if camera.camera_id not in maps:
                    maps.clear()  # one camera's maps at a time: the views of a camera usually follow each other
                    maps[camera.camera_id] = undistortion_maps(camera, K) if camera.is_distorted else None
                remap = maps[camera.camera_id]
                _write_view(
                    path, camera, image, K, remap, plan.size, plan.depth_ranges[v], params, image_file, cam_file
                )
                written += 1
            bar.update(1)
        bar.close()
        write_pair_file(scene_dir / "pair.txt", _pairs(plan, params))
        _write_views_table(scene_dir / VIEWS, plan.views)
        _write_manifest(plan, params, complete=True, undistorted=undistorted)
    return ImportSummary(
        scene_dir,
        len(plan.views),
        written,
        len(plan.views) - written,
        undistorted,
        len(plan.model.points),
        plan.size,
        {v: (float(lo), float(hi)) for v, (lo, hi) in enumerate(plan.depth_ranges)},
    )


# ------------------------------------------------------------------------------------------- undistortion


def undistorted_intrinsics(camera: ColmapCamera) -> np.ndarray:
    """``(3, 3)`` K (this project's convention) of the pinhole image, ``camera.width x camera.height``, that
    the undistortion resamples ``camera``'s photographs to, with no invalid border (module docstring).
    A camera without distortion keeps its own K."""
    K = camera.K
    if not camera.is_distorted:
        return K
    width, height, dist = camera.width, camera.height, camera.distortion
    u, v = np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64)
    left, right = (_undistort_points(np.stack([np.full(height, x), v], 1), K, dist) for x in (0.0, width - 1.0))
    top, bottom = (_undistort_points(np.stack([u, np.full(width, y)], 1), K, dist) for y in (0.0, height - 1.0))
    x0, x1 = left[:, 0].max(), right[:, 0].min()  # normalised coordinates of the inscribed rectangle
    y0, y1 = top[:, 1].max(), bottom[:, 1].min()
    if not (x1 > x0 and y1 > y0 and np.all(np.isfinite([x0, x1, y0, y1]))):
        raise ValueError(
            f"camera {camera.camera_id} ({camera.model} {camera.params.tolist()}): its distortion folds the image "
            "over; it cannot be undistorted to a pinhole camera"
        )
    fx, fy = K[0, 0], K[1, 1]
    scale = max((width - 1) / (fx * (x1 - x0)), (height - 1) / (fy * (y1 - y0)))
    for _ in range(200):
        new = np.array(
            [
                [scale * fx, 0.0, (width - 1) / 2 - scale * fx * (x0 + x1) / 2],
                [0.0, scale * fy, (height - 1) / 2 - scale * fy * (y0 + y1) / 2],
                [0.0, 0.0, 1.0],
            ]
        )
        if _border_inside(camera, new):
            return new
        scale *= 1.001
    raise ValueError(f"camera {camera.camera_id} ({camera.model}): found no pinhole camera without invalid border")


def undistortion_maps(camera: ColmapCamera, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps ``(H, W)`` float32: where in ``camera``'s photograph each pixel of the pinhole image with
    intrinsics ``K`` lies (both in this project's pixel convention)."""
    size = (camera.width, camera.height)
    return cv2.initUndistortRectifyMap(camera.K, camera.distortion, None, K, size, cv2.CV_32FC1)


def undistort_image(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``image`` ``(H, W[, C])`` resampled (bilinear) through :func:`undistortion_maps`' ``maps``."""
    return cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _undistort_points(uv: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalised undistorted coordinates ``(N, 2)`` of pixels ``uv`` ``(N, 2)``, iterated to convergence."""
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    src = uv.reshape(-1, 1, 2).astype(np.float64)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4
        out = cv2.undistortPointsIter(src, K, dist, None, None, criteria)
    else:  # OpenCV 5 folded it into undistortPoints
        out = cv2.undistortPoints(src, K, dist, R=None, P=None, criteria=criteria)
    return out.reshape(-1, 2)


def _border_inside(camera: ColmapCamera, K_new: np.ndarray) -> bool:
    """Do the pinhole image's edge pixels, distorted back, all land inside the photograph?"""
    width, height = camera.width, camera.height
    u, v = np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64)
    border = np.concatenate(
        [
            np.stack([u, np.zeros(width)], 1),
            np.stack([u, np.full(width, height - 1.0)], 1),
            np.stack([np.zeros(height), v], 1),
            np.stack([np.full(height, width - 1.0), v], 1),
        ]
    )
    rays = np.concatenate([border, np.ones((len(border), 1))], 1) @ np.linalg.inv(K_new).T
    uv, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), camera.K, camera.distortion)
    uv = uv.reshape(-1, 2)
    tol = _BORDER_TOL
    return bool(np.all(uv >= -tol) and np.all(uv[:, 0] <= width - 1 + tol) and np.all(uv[:, 1] <= height - 1 + tol))


# ------------------------------------------------------------------------------------------------ planning


def _plan(model_dir, image_dir, out_root, scene: str, params: ImportParams, overwrite: bool) -> _Plan:
    model = read_colmap_model(model_dir)
    images_file = model.files[1]
    views = sorted(model.images.values(), key=lambda image: image.name)
    if len(views) < 3:
        raise MVSFormatError(
            images_file, f"the model has {len(views)} registered images; multi-view stereo needs at least 3"
        )
    ids, xyz = _point_table(model)
    depths = {image.image_id: _depths_seen(ids, xyz, image) for image in views}
    few = [image.name for image in views if len(depths[image.image_id]) < params.min_points]
    if few:  # registered, but too few points for a depth range: left out, as the photographs that did not register
        log.warning(
            "%d registered images see fewer than %d sparse points (min_points) and are left out: %s",
            len(few),
            params.min_points,
            ", ".join(few),
        )
        views = [image for image in views if image.name not in set(few)]
        if len(views) < 3:
            raise MVSFormatError(
                images_file,
                f"{len(views)} registered images see at least {params.min_points} sparse points (min_points); "
                f"multi-view stereo needs 3 (left out: {', '.join(few)})",
            )
    image_dir = Path(image_dir)
    if not image_dir.is_dir():
        raise MVSFormatError(image_dir, "image folder does not exist")
    paths = [image_dir / image.name for image in views]
    missing = [image.name for image, path in zip(views, paths, strict=True) if not path.is_file()]
    if missing:
        listed = ", ".join(missing[:_MAX_LISTED]) + (", ..." if len(missing) > _MAX_LISTED else "")
        raise MVSFormatError(
            image_dir, f"{len(missing)} of the {len(views)} images of the model {model.path} are missing: {listed}"
        )
    sizes = set()
    for image, path in zip(views, paths, strict=True):
        camera = model.cameras[image.camera_id]
        actual = _image_size(path)
        if actual != (camera.width, camera.height):
            raise MVSFormatError(
                path,
                f"image is {actual[0]}x{actual[1]}, but its camera {camera.camera_id} in {model.files[0]} is "
                f"{camera.width}x{camera.height} (resized or rotated since structure from motion?)",
            )
        sizes.add(_output_size(camera, params))
    if len(sizes) > 1:
        raise MVSFormatError(
            model.files[0],
            f"the cameras give views of different sizes {sorted(sizes)}; set image_size to write them all at one",
        )
    intrinsics = {}
    for camera_id in sorted({image.camera_id for image in views}):
        try:
            intrinsics[camera_id] = undistorted_intrinsics(model.cameras[camera_id])
        except ValueError as error:
            raise MVSFormatError(model.files[0], str(error)) from None
    depth_ranges = _depth_ranges([depths[image.image_id] for image in views], params)
    source = {"model": str(model.path.resolve()), "model_format": model.format, "images": str(image_dir.resolve())}
    fingerprint = _fingerprint(model, views, paths, params, source)
    scene_dir = Path(out_root) / scene
    _output_state(scene_dir, fingerprint, overwrite)
    return _Plan(model, scene_dir, views, paths, sizes.pop(), intrinsics, depth_ranges, fingerprint, source)


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) as stored (EXIF orientation not applied, as COLMAP reads it), from the header if possible."""
    try:
        from PIL import Image  # installed with matplotlib; reads the header alone

        with Image.open(path) as image:
            return image.size
    except (ImportError, OSError):  # PIL's UnidentifiedImageError is an OSError
        pass
    pixels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if pixels is None:
        raise MVSFormatError(path, "cannot decode the image (corrupt, truncated or not an image)")
    return pixels.shape[1], pixels.shape[0]


def _output_size(camera: ColmapCamera, params: ImportParams) -> tuple[int, int]:
    if params.image_size is not None:
        return params.image_size
    width, height = camera.width, camera.height
    if params.max_side is None or max(width, height) <= params.max_side:
        return width, height
    scale = params.max_side / max(width, height)
    return max(1, round(width * scale)), max(1, round(height * scale))


def _point_table(model: ColmapModel) -> tuple[np.ndarray, np.ndarray]:
    """Sorted point ids ``(P,)`` and their coordinates ``(P, 3)``."""
    ids = np.array(sorted(model.points), dtype=np.int64)
    xyz = np.array([model.points[i].xyz for i in ids.tolist()]).reshape(-1, 3)
    return ids, xyz


def _depths_seen(ids: np.ndarray, xyz: np.ndarray, image: ColmapImage) -> np.ndarray:
    """The z-depths of the sparse points ``image`` observes (in the point table ``ids``, ``xyz`` of
    :func:`_point_table`), those in front of it."""
    seen = np.unique(image.point3D_ids[image.point3D_ids >= 0])
    at = np.minimum(np.searchsorted(ids, seen), max(len(ids) - 1, 0))
    seen_at = at[ids[at] == seen] if len(ids) else at[:0]  # a track's point the model lacks is left out
    z = xyz[seen_at] @ image.R[2] + image.tvec[2]
    return z[z > 0]


def _depth_ranges(depths: list[np.ndarray], params: ImportParams) -> np.ndarray:
    """``(V, 2)``: each view's (depth_min, depth_max) from the z-depths ``depths[v]`` of the sparse points it sees
    (at least ``params.min_points``), by the rule in the module docstring."""
    ranges = np.zeros((len(depths), 2))
    for v, z in enumerate(depths):
        # percentiles: robust to SfM's outliers; margin: for the surface the points leave unsampled (docstring)
        low, high = np.percentile(z, params.depth_percentiles)
        width = max(high - low, 0.01 * high)  # a flat, camera-facing scene still gets a range
        ranges[v] = max(low - params.depth_margin * width, 0.5 * low), high + params.depth_margin * width
    return ranges


def _fingerprint(model: ColmapModel, views, paths, params: ImportParams, source: dict) -> str:
    digest = hashlib.sha256()
    for path in model.files:
        with open(path, "rb") as f:
            while chunk := f.read(1 << 22):
                digest.update(chunk)
    stats = [(image.name, p.stat().st_size, p.stat().st_mtime_ns) for image, p in zip(views, paths, strict=True)]
    key = {"format": FORMAT, "source": source, "model": digest.hexdigest(), "images": stats, "params": asdict(params)}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def _output_state(scene_dir: Path, fingerprint: str, overwrite: bool) -> str:
    """``new``, ``resume`` (the same import, maybe unfinished) or ``overwrite``; refuses anything else."""
    if not scene_dir.exists() or not any(p.name != _LOCK for p in scene_dir.iterdir()):
        return "new"
    manifest = scene_dir / MANIFEST
    if manifest.is_file():
        try:
            found = json.loads(manifest.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            found = {}
        if found.get("fingerprint") == fingerprint:
            return "resume"
        if overwrite:
            return "overwrite"
        source = found.get("source", {}).get("model", "an unreadable manifest")
        raise FileExistsError(
            f"{scene_dir} holds another import (of {source}, fingerprint {found.get('fingerprint')}, now "
            f"{fingerprint}: another model, other images or other parameters); choose another scene or overwrite"
        )
    if overwrite:
        return "overwrite"
    raise FileExistsError(f"{scene_dir} exists and is not an import folder; refusing to write into it (or overwrite)")


# ------------------------------------------------------------------------------------------------- writing


def _remove_owned(scene_dir: Path) -> None:
    for name in _OWNED:
        path = scene_dir / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


def _write_view(
    path: Path,
    camera: ColmapCamera,
    image: ColmapImage,
    K: np.ndarray,
    maps: tuple[np.ndarray, np.ndarray] | None,
    size: tuple[int, int],
    depth_range: np.ndarray,
    params: ImportParams,
    image_file: Path,
    cam_file: Path,
) -> None:
    import torch  # here, not at the top: the checks before writing need none

    from mvsself.geometry.cameras import scale_intrinsics  # the one statement of the resize rule

    pixels = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if pixels is None:
        raise MVSFormatError(path, "cannot decode the image (corrupt, truncated or not an image)")
    if (pixels.shape[1], pixels.shape[0]) != (camera.width, camera.height):
        raise MVSFormatError(
            path,
            f"image is {pixels.shape[1]}x{pixels.shape[0]}, its camera {camera.width}x{camera.height} "
            "(changed during the import?)",
        )
    if maps is not None:
        pixels = undistort_image(pixels, maps)
    if size != (camera.width, camera.height):
        shrink = size[0] < camera.width
        pixels = cv2.resize(pixels, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    sx, sy = size[0] / camera.width, size[1] / camera.height
    K_out = scale_intrinsics(torch.from_numpy(K), sx, sy).numpy()
    depth_min, depth_max = (float(x) for x in depth_range)
    interval = (depth_max - depth_min) / params.depth_num
    write_image(image_file, cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB))
    write_cam_file(cam_file, Camera(K_out, image.cam_T_world, depth_min, interval, params.depth_num, depth_max, size))


def _pairs(plan: _Plan, params: ImportParams) -> dict[int, list[tuple[int, float]]]:
    """Each view's ``n_sources`` best other views by MVSNet's score over the sparse points both see."""
    ids, xyz = _point_table(plan.model)
    tracks = [plan.model.points[i].image_ids for i in ids.tolist()]
    rows = np.repeat(np.arange(len(ids)), [len(t) for t in tracks])
    image_ids = np.array([image.image_id for image in plan.views])  # view order
    by_id = np.argsort(image_ids)
    views = by_id[np.searchsorted(image_ids[by_id], np.concatenate(tracks))] if tracks else np.zeros(0, np.int64)
    centers = np.array([-image.R.T @ image.tvec for image in plan.views])
    scores = view_selection_scores_sparse(centers, xyz, rows, views, params.theta0, params.sigma1, params.sigma2)
    n = min(params.n_sources, len(plan.views) - 1)
    pairs = {}
    for ref in range(len(plan.views)):
        order = [int(j) for j in np.argsort(-scores[ref], kind="stable") if j != ref][:n]
        pairs[ref] = [(j, float(scores[ref, j])) for j in order]
    return pairs


def _write_views_table(path: Path, views: list[ColmapImage]) -> None:
    lines = ["# view colmap_image_id image_name (relative to the image folder; the rest of the line, spaces kept)"]
    lines += [f"{v} {image.image_id} {image.name}" for v, image in enumerate(views)]
    with atomic_write(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def _write_manifest(plan: _Plan, params: ImportParams, complete: bool, undistorted: int | None = None) -> None:
    content = {
        "format": FORMAT,
        "fingerprint": plan.fingerprint,
        "complete": complete,
        "source": plan.source,
        "params": asdict(params),
        "counts": {
            "views": len(plan.views),
            "cameras": len({image.camera_id for image in plan.views}),
            "points": len(plan.model.points),
            "undistorted_views": undistorted,
        },
        "image_size": list(plan.size),
        "views": VIEWS,
    }
    with atomic_write(plan.scene_dir / MANIFEST, "w") as f:
        json.dump(content, f, indent=2)
