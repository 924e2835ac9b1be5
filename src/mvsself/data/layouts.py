"""Folder layouts on disk -> :class:`~mvsself.types.Scene`. The only module that knows folder names.

Two layouts, both MVSNet's:

* **DTU training layout** (one root for all scans, one shared camera rig)::

      Cameras/train/{view:08d}_cam.txt     Cameras/pair.txt
      Rectified/scan{N}_train/rect_{view+1:03d}_{light}_r5000.png
      Rectified/scan{N}/rect_{view+1:03d}_{light}_r5000.png    (high resolution, optional)
      Depths/scan{N}_train/depth_map_{view:04d}.pfm          (optional)
      Points/stl/stl{N:03d}_total.ply  ObsMask/ObsMask{N}_10.mat  ObsMask/Plane{N}.mat  (optional)

* **Test layout** (DTU test scans, Tanks and Temples, real photographs), one folder a scene::

      {scene}/cams/{view:08d}_cam.txt  {scene}/images/{view:08d}.jpg|png  {scene}/pair.txt
      {scene}/depths/{view:08d}.pfm  {scene}/masks/{view:08d}.png      (optional)

Every pattern is a field of a layout dataclass, so a differently named copy of a dataset
needs a config override, not code.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path

from mvsself.data.transforms import resize_camera
from mvsself.io import MVSFormatError, check_pair_views, image_size, read_cam_file, read_pair_file
from mvsself.types import Camera, EvalGroundTruth, Scene, View

SINGLE_LIGHT = -1


def scan_number(scene: str) -> int:
    match = re.fullmatch(r"scan(\d+)", scene)
    if match is None:
        raise ValueError(f"DTU scene names look like 'scan24', got {scene!r}")
    return int(match.group(1))


def scene_name(scene: str | int) -> str:
    """``24`` or ``"24"`` -> ``"scan24"``; other names unchanged."""
    return f"scan{int(scene)}" if isinstance(scene, int) or str(scene).isdigit() else str(scene)


def _fmt(pattern: str, scene: str, view: int | None = None, light: int | None = None) -> str:
    fields = {"scan": scene, "scene": scene}
    if re.fullmatch(r"scan\d+", scene):
        fields["scan_num"] = scan_number(scene)
    if view is not None:
        fields.update(view=view, view1=view + 1)
    if light is not None:
        fields["light"] = light
    return pattern.format(**fields)


@dataclass(frozen=True)
class DTUTrainingLayout:
    cams: str = "Cameras/train/{view:08d}_cam.txt"
    pairs: str = "Cameras/pair.txt"
    image: str = "Rectified/{scan}_train/rect_{view1:03d}_{light}_r5000.png"
    hr_image: str = "Rectified/{scan}/rect_{view1:03d}_{light}_r5000.png"
    depth: str = "Depths/{scan}_train/depth_map_{view:04d}.pfm"
    points: str = "Points/stl/stl{scan_num:03d}_total.ply"
    obs_mask: str = "ObsMask/ObsMask{scan_num}_10.mat"
    plane: str = "ObsMask/Plane{scan_num}.mat"

    def path(self, root: Path, field: str, scene: str, view: int | None = None, light: int | None = None) -> Path:
        return Path(root) / _fmt(getattr(self, field), scene, view, light)


@dataclass(frozen=True)
class TestLayout:
    cams: str = "{scene}/cams/{view:08d}_cam.txt"
    pairs: str = "{scene}/pair.txt"
    image: str = "{scene}/images/{view:08d}"  # + one of image_suffixes
    image_suffixes: tuple[str, ...] = (".jpg", ".png", ".jpeg", ".JPG", ".PNG")
    depth: str = "{scene}/depths/{view:08d}.pfm"
    mask: str = "{scene}/masks/{view:08d}.png"

    def path(self, root: Path, field: str, scene: str, view: int | None = None) -> Path:
        return Path(root) / _fmt(getattr(self, field), scene, view)


def _sized_camera(camera: Camera, actual: tuple[int, int], intrinsics_size, cam_path: Path, image: Path) -> Camera:
    """Attach the image size ``K`` refers to, rescaling ``K`` when the file was written for another size."""
    if intrinsics_size is None or tuple(intrinsics_size) == actual:
        sized = replace(camera, image_size=actual)
    else:
        sized = resize_camera(replace(camera, image_size=tuple(intrinsics_size)), actual, source=cam_path)
    cx, cy = sized.K[0, 2], sized.K[1, 2]
    if not (0 <= cx <= actual[0] and 0 <= cy <= actual[1]):
        raise MVSFormatError(
            cam_path,
            f"principal point ({cx:.1f}, {cy:.1f}) lies outside the {actual[0]}x{actual[1]} image {image}; "
            "the intrinsics were written for another image size: set data.intrinsics_size to it",
        )
    return sized


def parse_dtu_training_scan(
    root: str | Path,
    scene: str | int,
    lights: list[int] | tuple[int, ...] = tuple(range(7)),
    layout: DTUTrainingLayout = DTUTrainingLayout(),
    intrinsics_size: tuple[int, int] | None = None,
) -> Scene:
    """One scan of the DTU training layout. Every file is checked to exist; cameras are parsed."""
    root, scene = Path(root), scene_name(scene)
    pair_path = layout.path(root, "pairs", scene)
    pairs = read_pair_file(pair_path)
    cameras = {v: read_cam_file(layout.path(root, "cams", scene, v)) for v in sorted(pairs)}
    check_pair_views(pair_path, pairs, cameras)
    first_image = layout.path(root, "image", scene, min(cameras), lights[0])
    if not first_image.is_file():
        raise MVSFormatError(
            first_image, f"missing image of view {min(cameras)}, light {lights[0]} named in {pair_path}"
        )
    actual = image_size(first_image)  # all views of a scan share one size; the dataset checks each image
    views = {}
    for v, camera in cameras.items():
        images = {light: layout.path(root, "image", scene, v, light) for light in lights}
        for light, path in images.items():
            if not path.is_file():
                raise MVSFormatError(path, f"missing image of view {v}, light {light} named in {pair_path}")
        hr_images = {light: layout.path(root, "hr_image", scene, v, light) for light in lights}
        if not all(p.is_file() for p in hr_images.values()):
            hr_images = {}
        depth = layout.path(root, "depth", scene, v)
        camera = _sized_camera(camera, actual, intrinsics_size, layout.path(root, "cams", scene, v), images[lights[0]])
        views[v] = View(v, camera, images, hr_images, _existing(depth))
    return Scene(scene, views, pairs, dtu_eval_ground_truth(root, scene, layout))


def dtu_eval_ground_truth(
    root: str | Path, scene: str, layout: DTUTrainingLayout = DTUTrainingLayout()
) -> EvalGroundTruth:
    """The scan's DTU point-cloud ground truth files under ``root`` (each ``None`` when absent)."""
    return EvalGroundTruth(*(_existing(layout.path(Path(root), f, scene)) for f in ("points", "obs_mask", "plane")))


def _existing(path: Path) -> Path | None:
    return path if path.is_file() else None


def parse_test_layout_scene(
    root: str | Path, scene: str, layout: TestLayout = TestLayout(), intrinsics_size: tuple[int, int] | None = None
) -> Scene:
    """One scene of the MVSNet test layout (single lighting)."""
    root = Path(root)
    scene_dir = root / scene
    if not scene_dir.is_dir():
        raise MVSFormatError(scene_dir, "scene folder does not exist")
    pair_path = layout.path(root, "pairs", scene)
    pairs = read_pair_file(pair_path)
    views = {}
    for v in sorted(pairs):
        cam_path = layout.path(root, "cams", scene, v)
        if not cam_path.is_file():
            raise MVSFormatError(pair_path, f"names view {v}, but its camera file {cam_path} does not exist")
        stem = layout.path(root, "image", scene, v)
        image = next(
            (stem.with_name(stem.name + s) for s in layout.image_suffixes if stem.with_name(stem.name + s).is_file()),
            None,
        )
        if image is None:
            raise MVSFormatError(
                pair_path, f"names view {v}, but there is no image {stem}{{{','.join(layout.image_suffixes)}}}"
            )
        camera = _sized_camera(read_cam_file(cam_path), image_size(image), intrinsics_size, cam_path, image)
        depth, mask = layout.path(root, "depth", scene, v), layout.path(root, "mask", scene, v)
        views[v] = View(v, camera, {SINGLE_LIGHT: image}, {}, _existing(depth), _existing(mask))
    check_pair_views(pair_path, pairs, views)
    return Scene(scene, views, pairs)


def read_scan_list(spec: str | Path | list) -> list[str]:
    """A split: a list of names / numbers, a list file (one name a line), or ``mvsnet:<split>``
    for the standard MVSNet DTU lists shipped with the package (``train``, ``val``, ``test``)."""
    if isinstance(spec, (list, tuple)) or (hasattr(spec, "__iter__") and not isinstance(spec, (str, Path))):
        return [scene_name(s) for s in spec]
    spec = str(spec)
    if spec.startswith("mvsnet:"):
        path = Path(__file__).parent / "lists" / "dtu" / f"{spec.split(':', 1)[1]}.txt"
        if not path.is_file():
            raise ValueError(f"unknown packaged split {spec!r}; expected mvsnet:train, mvsnet:val or mvsnet:test")
    else:
        path = Path(spec)
    if not path.is_file():
        raise MVSFormatError(path, "scan list file does not exist")
    return [
        scene_name(line.strip()) for line in path.read_text().splitlines() if line.strip() and not line.startswith("#")
    ]
