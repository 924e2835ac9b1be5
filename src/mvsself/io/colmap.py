"""COLMAP sparse models, text or binary, read with NumPy alone (no pycolmap needed).

A model is a folder with three files, ``cameras``, ``images`` and ``points3D``, all ``.txt`` or all
``.bin`` (COLMAP's newer ``rigs`` and ``frames`` files may sit beside them; they are not needed: every
image in ``images`` is registered and carries its own composed pose). Text::

    cameras.txt   CAMERA_ID MODEL WIDTH HEIGHT PARAMS...
    images.txt    IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME       (two lines an image:)
                  X Y POINT3D_ID X Y POINT3D_ID ...                  (its 2D points; may be empty)
    points3D.txt  POINT3D_ID X Y Z R G B ERROR IMAGE_ID POINT2D_IDX ...

Binary (little-endian): ``cameras.bin`` u64 count, then per camera u32 id, i32 model id, u64 width,
u64 height, f64 params; ``images.bin`` u64 count, then per image u32 id, f64 qvec[4], f64 tvec[3],
u32 camera id, the name NUL-terminated, u64 count and (f64 x, f64 y, u64 point3D id) each (2^64 - 1 = none);
``points3D.bin`` u64 count, then per point u64 id, f64 xyz[3], u8 rgb[3], f64 error, u64 track length and
(u32 image id, u32 point2D index) each.

Conventions: the pose ``(qvec, tvec)`` is world->camera, ``x_cam = R(qvec) x_world + tvec``, as this
project's ``cam_T_world``; ``qvec`` is (w, x, y, z). COLMAP puts the centre of the first pixel at
(0.5, 0.5), this project at (0, 0) (:mod:`mvsself.geometry.cameras`): :attr:`ColmapCamera.K` converts,
2D points (:attr:`ColmapImage.xys`) stay in COLMAP's coordinates.

Camera models: ``SIMPLE_PINHOLE``, ``PINHOLE`` (no distortion), ``SIMPLE_RADIAL``, ``RADIAL``, ``OPENCV``
and ``FULL_OPENCV``, whose distortions are OpenCV's (:attr:`ColmapCamera.distortion`). Any other model
(the fisheye ones, ``FOV``, ``THIN_PRISM_FISHEYE``, ...) is an error naming it, the camera and the file.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mvsself.io.errors import MVSFormatError

# Supported models: name -> (COLMAP model id, parameter names in COLMAP's order).
CAMERA_MODELS: dict[str, tuple[int, tuple[str, ...]]] = {
    "SIMPLE_PINHOLE": (0, ("f", "cx", "cy")),
    "PINHOLE": (1, ("fx", "fy", "cx", "cy")),
    "SIMPLE_RADIAL": (2, ("f", "cx", "cy", "k")),
    "RADIAL": (3, ("f", "cx", "cy", "k1", "k2")),
    "OPENCV": (4, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")),
    "FULL_OPENCV": (6, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")),
}
# COLMAP's other models, named in errors.
UNSUPPORTED_MODELS: dict[int, str] = {
    5: "OPENCV_FISHEYE",
    7: "FOV",
    8: "SIMPLE_RADIAL_FISHEYE",
    9: "RADIAL_FISHEYE",
    10: "THIN_PRISM_FISHEYE",
    11: "RAD_TAN_THIN_PRISM_FISHEYE",
    12: "SIMPLE_DIVISION",
    13: "DIVISION",
    14: "SIMPLE_FISHEYE",
    15: "FISHEYE",
    16: "EUCM",
    17: "EQUIRECTANGULAR",
}
_MODEL_BY_ID = {model_id: name for name, (model_id, _) in CAMERA_MODELS.items()}
_FILES = ("cameras", "images", "points3D")
_NO_POINT = -1  # a 2D point without a 3D point (COLMAP writes -1 in text, 2^64 - 1 in binary)
_POINT2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<i8")])
_TRACK = np.dtype([("image", "<u4"), ("point2D", "<u4")])


@dataclass(frozen=True, eq=False)
class ColmapCamera:
    """One camera: ``params`` in COLMAP's order for ``model`` (pixel centres at +0.5, as COLMAP has them)."""

    camera_id: int
    model: str
    width: int
    height: int
    params: np.ndarray  # (n,) float64

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` intrinsics in this project's convention (first pixel's centre at (0, 0)), ``width x height``."""
        p = self.params
        fx, fy, cx, cy = (p[0], p[0], p[1], p[2]) if CAMERA_MODELS[self.model][1][0] == "f" else p[:4]
        return np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """OpenCV's coefficients ``(k1, k2, p1, p2[, k3, k4, k5, k6])`` (8: the rational model); empty for pinholes."""
        p = self.params
        if self.model in ("SIMPLE_PINHOLE", "PINHOLE"):
            return np.zeros(0)
        if self.model == "SIMPLE_RADIAL":
            return np.array([p[3], 0.0, 0.0, 0.0])
        if self.model == "RADIAL":
            return np.array([p[3], p[4], 0.0, 0.0])
        if self.model == "OPENCV":
            return p[4:8].copy()
        return p[4:12].copy()  # FULL_OPENCV: k1 k2 p1 p2 k3 k4 k5 k6, OpenCV's order too

    @property
    def is_distorted(self) -> bool:
        """True when the model has a distortion term that is not exactly zero."""
        return bool(np.any(self.distortion != 0))


@dataclass(frozen=True, eq=False)
class ColmapImage:
    """One registered image: its world->camera pose, its camera and its 2D points."""

    image_id: int
    qvec: np.ndarray  # (4,) float64 unit quaternion (w, x, y, z) of the world->camera rotation
    tvec: np.ndarray  # (3,) float64 world->camera translation
    camera_id: int
    name: str  # path relative to the image folder, as COLMAP stores it
    xys: np.ndarray  # (N, 2) float64 2D points, COLMAP pixel coordinates (first pixel's centre at (0.5, 0.5))
    point3D_ids: np.ndarray  # (N,) int64, -1 where a 2D point has no 3D point

    @property
    def R(self) -> np.ndarray:
        """``(3, 3)`` world->camera rotation."""
        return quaternion_to_rotation(self.qvec)

    @property
    def cam_T_world(self) -> np.ndarray:
        """``(4, 4)`` world->camera extrinsics."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.tvec
        return T


@dataclass(frozen=True, eq=False)
class ColmapPoint:
    """One 3D point and its track: it was seen as 2D point ``point2D_idxs[k]`` of image ``image_ids[k]``."""

    point3D_id: int
    xyz: np.ndarray  # (3,) float64 world coordinates
    rgb: np.ndarray  # (3,) uint8
    error: float  # mean reprojection error, pixels (-1 when not computed)
    image_ids: np.ndarray  # (L,) int64
    point2D_idxs: np.ndarray  # (L,) int64


@dataclass(frozen=True, eq=False)
class ColmapModel:
    """A sparse model as read from ``path`` (``format`` ``text`` or ``binary``), keyed by COLMAP's ids."""

    path: Path
    format: str
    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points: dict[int, ColmapPoint]

    @property
    def files(self) -> list[Path]:
        """The three files the model was read from."""
        suffix = ".txt" if self.format == "text" else ".bin"
        return [self.path / f"{name}{suffix}" for name in _FILES]


def quaternion_to_rotation(qvec: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation of a unit quaternion (w, x, y, z)."""
    w, x, y, z = qvec
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def colmap_model_format(model_dir: str | Path) -> str:
    """``binary`` or ``text``: which complete set of files ``model_dir`` holds (binary when both)."""
    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise MVSFormatError(model_dir, "COLMAP model folder does not exist")
    present = {ext: [n for n in _FILES if (model_dir / f"{n}{ext}").is_file()] for ext in (".bin", ".txt")}
    for ext, fmt in ((".bin", "binary"), (".txt", "text")):
        if len(present[ext]) == len(_FILES):
            return fmt
    partial = [f"{n}{ext}" for ext, names in present.items() for n in names]
    if partial:
        missing = [f"{n}{ext}" for ext, names in present.items() if names for n in _FILES if n not in names]
        raise MVSFormatError(model_dir, f"incomplete COLMAP model: has {partial} but not {missing}")
    nested = sorted(p.name for p in model_dir.iterdir() if p.is_dir() and (p / "cameras.bin").is_file())
    nested += sorted(p.name for p in model_dir.iterdir() if p.is_dir() and (p / "cameras.txt").is_file())
    hint = f"; sub-folders holding one: {sorted(set(nested))} (e.g. sparse/0)" if nested else ""
    raise MVSFormatError(
        model_dir, f"no COLMAP model here: expected cameras, images and points3D as .bin or .txt{hint}"
    )


def read_colmap_model(model_dir: str | Path) -> ColmapModel:
    """Read and cross-check a sparse model (text or binary, by the files present); errors name file and line."""
    model_dir = Path(model_dir)
    fmt = colmap_model_format(model_dir)
    if fmt == "binary":
        cameras = _read_cameras_bin(model_dir / "cameras.bin")
        images = _read_images_bin(model_dir / "images.bin")
        points = _read_points_bin(model_dir / "points3D.bin")
        image_lines = point_lines = None
    else:
        cameras = _read_cameras_text(model_dir / "cameras.txt")
        images, image_lines = _read_images_text(model_dir / "images.txt")
        points, point_lines = _read_points_text(model_dir / "points3D.txt")
    model = ColmapModel(model_dir, fmt, cameras, images, points)
    _cross_check(model, image_lines, point_lines)
    return model


# ----------------------------------------------------------------------------------------------- checks


def _unsupported(path: Path, line: int | None, camera_id: int, model: str) -> MVSFormatError:
    return MVSFormatError(
        path,
        f"camera {camera_id} uses the camera model {model}, which is not supported; supported: "
        f"{', '.join(CAMERA_MODELS)} (undistort the images with COLMAP's image_undistorter first)",
        line,
    )


def _camera(path: Path, line: int | None, camera_id: int, model: str, width: int, height: int, params) -> ColmapCamera:
    if model not in CAMERA_MODELS:
        raise _unsupported(path, line, camera_id, model)
    names = CAMERA_MODELS[model][1]
    params = np.asarray(params, dtype=np.float64)
    if len(params) != len(names):
        raise MVSFormatError(
            path, f"camera {camera_id} ({model}) needs {len(names)} parameters {names}, got {len(params)}", line
        )
    if width < 1 or height < 1:
        raise MVSFormatError(path, f"camera {camera_id} has the size {width}x{height}", line)
    if not np.all(np.isfinite(params)):
        raise MVSFormatError(path, f"camera {camera_id} has NaN or inf parameters {params.tolist()}", line)
    focal = params[:1] if names[0] == "f" else params[:2]
    if np.any(focal <= 0):
        raise MVSFormatError(path, f"camera {camera_id} has a focal length <= 0: {params.tolist()}", line)
    return ColmapCamera(camera_id, model, width, height, params)


def _unit_quaternion(path: Path, line: int | None, image_id: int, qvec) -> np.ndarray:
    qvec = np.asarray(qvec, dtype=np.float64)
    norm = float(np.linalg.norm(qvec))
    if not math.isfinite(norm) or abs(norm - 1) > 1e-3:
        raise MVSFormatError(path, f"image {image_id}: the rotation quaternion {qvec.tolist()} is not a unit one", line)
    return qvec / norm


def _cross_check(model: ColmapModel, image_lines: dict | None, point_lines: dict | None) -> None:
    """Every image's camera exists; every 2D point's 3D point exists; every track names an image's 2D point."""
    cameras_file, images_file, points_file = model.files
    point_ids = np.sort(np.fromiter(model.points, dtype=np.int64, count=len(model.points)))
    for image in model.images.values():
        line = image_lines[image.image_id] if image_lines else None
        if image.camera_id not in model.cameras:
            raise MVSFormatError(
                images_file,
                f"image {image.image_id} ({image.name}) names camera {image.camera_id}, not in {cameras_file.name}",
                line,
            )
        ids = image.point3D_ids[image.point3D_ids != _NO_POINT]
        unknown = ids[~np.isin(ids, point_ids)]
        if len(unknown):
            raise MVSFormatError(
                images_file,
                f"image {image.image_id} ({image.name}) names 3D points not in {points_file.name}: "
                f"{unknown[:5].tolist()}",
                line,
            )
    if not model.points:
        return
    image_ids = np.array(sorted(model.images), dtype=np.int64)
    n_points2D = np.array([len(model.images[i].xys) for i in image_ids.tolist()] + [0], dtype=np.int64)
    owners = np.array(list(model.points), dtype=np.int64)
    lengths = np.array([len(p.image_ids) for p in model.points.values()])
    track_images = np.concatenate([p.image_ids for p in model.points.values()])
    track_points2D = np.concatenate([p.point2D_idxs for p in model.points.values()])
    where = np.minimum(np.searchsorted(image_ids, track_images), max(len(image_ids) - 1, 0))
    known = image_ids[where] == track_images if len(image_ids) else np.zeros(len(track_images), bool)
    bad = ~known | (track_points2D >= n_points2D[np.where(known, where, -1)])
    if bad.any():
        k = int(np.argmax(bad))
        point_id = int(np.repeat(owners, lengths)[k])
        what = "a 2D point beyond those of" if known[k] else "an image not in"
        raise MVSFormatError(
            points_file,
            f"point {point_id}'s track names {what} {images_file.name}: image {track_images[k]}, "
            f"2D point {track_points2D[k]}",
            point_lines[point_id] if point_lines else None,
        )


# ------------------------------------------------------------------------------------------------- text


def _data_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of every line; comments and blank lines are kept for images.txt's point lines."""
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise MVSFormatError(path, "not a text file (a binary model named .txt?)") from None
    return [(i + 1, line) for i, line in enumerate(text.splitlines())]


def _is_data(line: str) -> bool:
    stripped = line.strip()
    return bool(stripped) and not stripped.startswith("#")


def _parse(path: Path, line: int, what: str, convert, tokens: list[str]):
    try:
        return [convert(t) for t in tokens]
    except ValueError:
        raise MVSFormatError(path, f"expected {what}, got {' '.join(tokens)!r}", line) from None


def _duplicate(path: Path, line: int | None, kind: str, key: int, seen: dict) -> None:
    if key in seen:
        raise MVSFormatError(path, f"{kind} {key} is listed twice", line)


def _read_cameras_text(path: Path) -> dict[int, ColmapCamera]:
    cameras: dict[int, ColmapCamera] = {}
    for line, text in _data_lines(path):
        if not _is_data(text):
            continue
        tokens = text.split()
        if len(tokens) < 4:
            raise MVSFormatError(path, f"expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS..., got {text.strip()!r}", line)
        camera_id, width, height = _parse(
            path, line, "integer CAMERA_ID, WIDTH, HEIGHT", int, [tokens[0], *tokens[2:4]]
        )
        params = _parse(path, line, "numeric camera parameters", float, tokens[4:])
        _duplicate(path, line, "camera", camera_id, cameras)
        cameras[camera_id] = _camera(path, line, camera_id, tokens[1], width, height, params)
    return cameras


def _read_images_text(path: Path) -> tuple[dict[int, ColmapImage], dict[int, int]]:
    images: dict[int, ColmapImage] = {}
    lines_of: dict[int, int] = {}
    rows = _data_lines(path)
    k = 0
    while k < len(rows):
        line, text = rows[k]
        k += 1
        if not _is_data(text):
            continue
        tokens = text.split(maxsplit=9)
        if len(tokens) < 10:
            raise MVSFormatError(
                path, f"expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got {text.strip()!r}", line
            )
        image_id, camera_id = _parse(path, line, "integer IMAGE_ID and CAMERA_ID", int, [tokens[0], tokens[8]])
        pose = _parse(path, line, "numeric QW QX QY QZ TX TY TZ", float, tokens[1:8])
        if not all(math.isfinite(v) for v in pose):
            raise MVSFormatError(path, f"image {image_id}: NaN or inf in its pose", line)
        if k >= len(rows):
            raise MVSFormatError(path, f"image {image_id} has no POINTS2D line after it (truncated?)", line)
        points_line, points_text = rows[k]
        k += 1
        xys, ids = _points2D_text(path, points_line, image_id, points_text.split())
        _duplicate(path, line, "image", image_id, images)
        qvec = _unit_quaternion(path, line, image_id, pose[:4])
        images[image_id] = ColmapImage(image_id, qvec, np.array(pose[4:7]), camera_id, tokens[9].strip(), xys, ids)
        lines_of[image_id] = line
    return images, lines_of


def _points2D_text(path: Path, line: int, image_id: int, tokens: list[str]) -> tuple[np.ndarray, np.ndarray]:
    if len(tokens) % 3:
        raise MVSFormatError(
            path, f"image {image_id}: the POINTS2D line holds {len(tokens)} numbers, not triples X Y POINT3D_ID", line
        )
    table = np.array(tokens, dtype=object).reshape(-1, 3)
    try:
        xys = table[:, :2].astype(np.float64)
        ids = table[:, 2].astype(np.int64)
    except ValueError:
        raise MVSFormatError(path, f"image {image_id}: the POINTS2D line holds something not a number", line) from None
    if not np.all(np.isfinite(xys)) or np.any(ids < _NO_POINT):
        raise MVSFormatError(path, f"image {image_id}: NaN, inf or a negative 3D point id among its 2D points", line)
    return xys.reshape(-1, 2), ids


def _read_points_text(path: Path) -> tuple[dict[int, ColmapPoint], dict[int, int]]:
    points: dict[int, ColmapPoint] = {}
    lines_of: dict[int, int] = {}
    for line, text in _data_lines(path):
        if not _is_data(text):
            continue
        tokens = text.split()
        if len(tokens) < 8 or (len(tokens) - 8) % 2:
            raise MVSFormatError(
                path,
                f"expected POINT3D_ID X Y Z R G B ERROR then (IMAGE_ID POINT2D_IDX) pairs, got {len(tokens)} numbers",
                line,
            )
        (point_id,) = _parse(path, line, "an integer POINT3D_ID", int, tokens[:1])
        xyz_error = _parse(path, line, "numeric X Y Z and ERROR", float, [*tokens[1:4], tokens[7]])
        rgb = _parse(path, line, "integer R G B", int, tokens[4:7])
        track = np.array(_parse(path, line, "integer (IMAGE_ID POINT2D_IDX) pairs", int, tokens[8:]), dtype=np.int64)
        if not all(math.isfinite(v) for v in xyz_error) or not all(0 <= c <= 255 for c in rgb) or np.any(track < 0):
            raise MVSFormatError(path, f"point {point_id}: NaN or inf, a colour outside 0..255 or a negative id", line)
        _duplicate(path, line, "point", point_id, points)
        points[point_id] = ColmapPoint(
            point_id, np.array(xyz_error[:3]), np.array(rgb, np.uint8), xyz_error[3], track[0::2], track[1::2]
        )
        lines_of[point_id] = line
    return points, lines_of


# ----------------------------------------------------------------------------------------------- binary


class _Reader:
    """Sequential little-endian reads from a file's bytes; running past the end is a named error."""

    def __init__(self, path: Path) -> None:
        self.path, self.data, self.pos = path, path.read_bytes(), 0

    def take(self, fmt: str, what: str) -> tuple:
        size = struct.calcsize(fmt)
        if self.pos + size > len(self.data):
            raise MVSFormatError(self.path, f"file ends inside {what} (truncated?)")
        values = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += size
        return values

    def array(self, dtype: np.dtype, count: int, what: str) -> np.ndarray:
        size = dtype.itemsize * count
        if count < 0 or self.pos + size > len(self.data):
            raise MVSFormatError(self.path, f"file ends inside {what} (truncated?)")
        values = np.frombuffer(self.data, dtype, count, self.pos)
        self.pos += size
        return values

    def name(self, what: str) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise MVSFormatError(self.path, f"file ends inside {what} (truncated?)")
        raw, self.pos = self.data[self.pos : end], end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise MVSFormatError(self.path, f"{what} is not UTF-8: {raw[:60]!r}") from None

    def finish(self, count: int, kind: str) -> None:
        if self.pos != len(self.data):
            raise MVSFormatError(
                self.path, f"{len(self.data) - self.pos} bytes left after the {count} {kind} its header declares"
            )


def _count(reader: _Reader, kind: str) -> int:
    (count,) = reader.take("<Q", f"the {kind} count")
    if count > len(reader.data):
        raise MVSFormatError(
            reader.path, f"declares {count} {kind} in a file of {len(reader.data)} bytes (not a model?)"
        )
    return count


def _read_cameras_bin(path: Path) -> dict[int, ColmapCamera]:
    reader = _Reader(path)
    cameras: dict[int, ColmapCamera] = {}
    n = _count(reader, "cameras")
    for k in range(n):
        camera_id, model_id, width, height = reader.take("<IiQQ", f"camera {k + 1} of {n}")
        name = _MODEL_BY_ID.get(model_id)
        if name is None:
            raise _unsupported(path, None, camera_id, UNSUPPORTED_MODELS.get(model_id, f"of unknown id {model_id}"))
        n_params = len(CAMERA_MODELS[name][1])
        params = reader.take(f"<{n_params}d", f"camera {camera_id}'s parameters")
        _duplicate(path, None, "camera", camera_id, cameras)
        cameras[camera_id] = _camera(path, None, camera_id, name, width, height, params)
    reader.finish(n, "cameras")
    return cameras


def _read_images_bin(path: Path) -> dict[int, ColmapImage]:
    reader = _Reader(path)
    images: dict[int, ColmapImage] = {}
    n = _count(reader, "images")
    for k in range(n):
        image_id, *pose, camera_id = reader.take("<I7dI", f"image {k + 1} of {n}")
        name = reader.name(f"image {image_id}'s name")
        (n_points,) = reader.take("<Q", f"image {image_id}'s 2D point count")
        table = reader.array(_POINT2D, n_points, f"image {image_id}'s 2D points")
        if not all(math.isfinite(v) for v in pose):
            raise MVSFormatError(path, f"image {image_id}: NaN or inf in its pose")
        _duplicate(path, None, "image", image_id, images)
        xys = np.stack([table["x"], table["y"]], axis=1)
        ids = table["id"].copy()  # 2^64 - 1 reads as -1 in int64: no 3D point
        images[image_id] = ColmapImage(
            image_id, _unit_quaternion(path, None, image_id, pose[:4]), np.array(pose[4:]), camera_id, name, xys, ids
        )
    reader.finish(n, "images")
    return images


def _read_points_bin(path: Path) -> dict[int, ColmapPoint]:
    reader = _Reader(path)
    points: dict[int, ColmapPoint] = {}
    n = _count(reader, "points")
    for k in range(n):
        point_id, x, y, z, r, g, b, error, length = reader.take("<Q3d3BdQ", f"point {k + 1} of {n}")
        track = reader.array(_TRACK, length, f"point {point_id}'s track")
        _duplicate(path, None, "point", point_id, points)
        points[point_id] = ColmapPoint(
            point_id,
            np.array([x, y, z]),
            np.array([r, g, b], np.uint8),
            error,
            track["image"].astype(np.int64),
            track["point2D"].astype(np.int64),
        )
    reader.finish(n, "points")
    return points
