"""Structure from motion from a folder of photographs, with pycolmap: COLMAP's sparse pipeline.

Three stages, each a function from files to files in its own folder of the work folder ``work_dir``::

    features/database.db   SIFT keypoints and descriptors, one camera per image size (every photograph of a
                           size shares it; ``single_camera=False``: one camera a photograph)
    matches/database.db    a copy of it with the matches and their two-view geometries: ``exhaustive`` (every
                           pair), ``sequential`` (each photograph with the next ``sequential_overlap`` ones by
                           name, as for video frames) or ``auto`` (exhaustive up to ``exhaustive_max_images``)
    sparse/0/              the largest model of the incremental mapping, COLMAP's binary files
                           (``cameras.bin``, ``images.bin``, ``points3D.bin``, ``rigs.bin``, ``frames.bin``),
                           which :func:`mvsself.photos.import_colmap` turns into the MVSNet layout
    sfm_summary.json       registered / total, the photographs that did not register (by name), sparse points,
                           mean reprojection error (px), mean track length, the cameras, each stage's time

**Resume.** A stage writes into ``.<stage>.tmp/`` and renames it when done, with ``done.json`` (its
parameters, their fingerprint, counts, time) inside; a rerun skips a stage whose marker has the fingerprint
it would have now. Each fingerprint includes the one of the stage before, so a changed parameter redoes its
stage and those after it (changed photographs, by name, size or time, redo everything).

**Camera model** (``camera_model``, measured; the importer undistorts the distorted ones): ``SIMPLE_RADIAL``
(one focal length, the principal point, one radial term) is the default. On DTU scan 24 (49 real photographs,
640x480) it, ``SIMPLE_PINHOLE`` and ``PINHOLE`` all register 49/49 at 0.44 px and come within 0.15-0.20 deg
(relative rotations, mean) and 0.9-1.1 mm (centres) of the calibration; ``OPENCV`` overfits (0.38 deg, and a
spurious second model). On a 10-view synthetic scene at 640x480 ``PINHOLE`` with the principal point refined
drifts (0.86 deg: two focal lengths and the principal point trade off against the rotations), ``SIMPLE_RADIAL``
stays at 0.10-0.13 deg, ``OPENCV`` breaks (wrong models).

**Principal point** (``refine_principal_point``): refined in the bundle adjustments (COLMAP's
``IncrementalPipelineOptions.ba_refine_principal_point``) when every camera has at least
``principal_point_min_images`` photographs; else left at the image centre (logged). On DTU scan 24, whose
principal point is 10 px off the centre, refining it brings the relative rotations from 0.45 to 0.18 deg (all 49
views) and from 0.63 to 0.33 deg (its first 15); on the synthetic scene, whose principal point is exactly at
the centre, it costs 0.08 deg at 10 views (0.045 -> 0.13) and nothing at 20 (0.045).

**A process of its own.** Each stage runs pycolmap in a fresh Python process (``python -m mvsself.photos.sfm
<stage folder>``, which imports no torch), never in the caller's: pycolmap and torch in one process can corrupt
each other's memory (colmap/colmap#3477: torch imported first, ``free(): invalid pointer`` in the feature
extraction; here CI's test run segfaulted a few tests after the structure-from-motion tests). The stage's
request and result travel as JSON files in its temporary folder; its progress bar and COLMAP's log go to the
caller's terminal. A missing pycolmap is an ``ImportError`` naming ``pip install 'mvsself[photos]'``, before any
work. :func:`similarity_umeyama` and :func:`pose_errors` compare cameras with reference ones (bench/sfm_accuracy.py,
tests/photos).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np

from mvsself.photos.folder import MIN_IMAGES, PHOTOS_EXTRA, PhotoFolder, check_pycolmap, scan_photo_folder

log = logging.getLogger(__name__)

FORMAT = 1  # of the work folder's stages
STAGES = ("features", "matches", "sparse")
MARKER = "done.json"
REQUEST, RESULT = "request.json", "result.json"  # a stage's child process: what to do, what it made
SUMMARY = "sfm_summary.json"
MATCHERS = ("auto", "exhaustive", "sequential")
# the models mvsself.io.colmap reads (and the importer undistorts); tests/photos checks they agree
CAMERA_MODELS = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")


@dataclass(frozen=True)
class SfmParams:
    """The structure-from-motion stages' parameters (the module docstring says how the defaults were chosen)."""

    matcher: str = "auto"  # auto | exhaustive | sequential
    exhaustive_max_images: int = 100  # auto: exhaustive up to this many photographs, sequential above
    sequential_overlap: int = 10  # sequential: each photograph is matched with this many next ones
    camera_model: str = "SIMPLE_RADIAL"
    single_camera: bool = True  # the photographs of one size share a camera; False: one camera a photograph
    refine_principal_point: bool = True
    principal_point_min_images: int = 10  # ... when every camera has at least this many photographs
    max_features: int = 8192  # SIFT features per photograph
    max_image_size: int = 3200  # SIFT runs on the photograph downscaled to this longer side (pixels)
    seed: int = 0
    num_threads: int = -1  # -1: every core

    def __post_init__(self) -> None:
        if self.matcher not in MATCHERS:
            raise ValueError(f"photos.matcher must be one of {MATCHERS}, got {self.matcher!r}")
        if self.camera_model not in CAMERA_MODELS:
            raise ValueError(f"photos.camera_model must be one of {CAMERA_MODELS}, got {self.camera_model!r}")
        for name in ("exhaustive_max_images", "sequential_overlap", "max_features", "max_image_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"photos.{name} must be >= 1, got {getattr(self, name)}")
        if self.principal_point_min_images < 1:
            raise ValueError(f"photos.principal_point_min_images must be >= 1, got {self.principal_point_min_images}")

    def resolved_matcher(self, n_images: int) -> str:
        """``exhaustive`` or ``sequential`` for ``n_images`` photographs."""
        if self.matcher != "auto":
            return self.matcher
        return "exhaustive" if n_images <= self.exhaustive_max_images else "sequential"


@dataclass
class SfmSummary:
    """What structure from motion made of a folder (``sfm_summary.json``)."""

    folder: str
    model_dir: str  # work_dir/sparse/0
    n_images: int
    n_registered: int
    unregistered: list[str]  # the photographs that did not register, by name
    n_points: int
    mean_reprojection_error_px: float
    mean_track_length: float
    cameras: list[dict]  # id, model, width, height, params (COLMAP's), images
    matcher: str
    refine_principal_point: bool  # as applied
    other_models: list[int]  # registered images of the models not kept
    times_s: dict[str, float]  # per stage: this run's time, or the time it took when it was made
    skipped: list[str] = field(default_factory=list)  # the stages finished by an earlier run

    def log_lines(self) -> list[str]:
        lines = [
            f"structure from motion of {self.folder}: {self.n_registered}/{self.n_images} photographs registered, "
            f"{self.n_points} sparse points, mean reprojection error {self.mean_reprojection_error_px:.3f} px, "
            f"mean track length {self.mean_track_length:.2f}, {len(self.cameras)} camera(s), {self.matcher} matching",
            "stage times: "
            + ", ".join(
                f"{k} {v:.1f} s" + (" (earlier run)" if k in self.skipped else "") for k, v in self.times_s.items()
            ),
        ]
        if self.unregistered:
            lines.append(f"{len(self.unregistered)} photographs did not register: {', '.join(self.unregistered)}")
        return lines


def require_pycolmap() -> Any:
    """pycolmap, imported (in a stage's child process only); an ``ImportError`` naming the extra when it is not
    installed."""
    try:
        import pycolmap
    except ImportError as error:
        raise ImportError(f"structure from motion needs pycolmap: {PHOTOS_EXTRA} ({error})") from error
    return pycolmap


def run_sfm(
    photos: PhotoFolder | str | Path,
    work_dir: str | Path,
    params: SfmParams | None = None,
    progress: bool = True,
    verbose: bool = False,
) -> SfmSummary:
    """Structure from motion of the photographs ``photos`` into ``work_dir`` (the module docstring), resuming
    finished stages; writes and returns the summary. ``verbose``: COLMAP's own log too."""
    from mvsself.io import exclusive_lock

    check_pycolmap()
    photos = photos if isinstance(photos, PhotoFolder) else scan_photo_folder(photos)
    params = params or SfmParams()
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    with exclusive_lock(work_dir / ".sfm.lock", f"running structure from motion in {work_dir}"):
        return _run_locked(photos, work_dir, params, progress, verbose)


def _run_locked(photos: PhotoFolder, work_dir: Path, params: SfmParams, progress: bool, verbose: bool) -> SfmSummary:
    groups = photos.by_size()
    files = [(n, *photos.sizes[n], *_stat(photos.root / n)) for n in photos.names]
    request = {
        "root": str(photos.root),
        "groups": [[w, h, names] for (w, h), names in groups.items()],
        "params": asdict(params),
        "progress": progress,
        "verbose": verbose,
    }
    features = {
        "format": FORMAT,
        "pycolmap": version("pycolmap"),
        "folder": str(photos.root.resolve()),
        "images": files,
        "camera_model": params.camera_model,
        "single_camera": params.single_camera,
        "max_features": params.max_features,
        "max_image_size": params.max_image_size,
    }

    def extract(tmp: Path) -> dict:
        for (width, height), names in groups.items():  # one extraction a size: a camera each
            log.info("features: %d photographs of %dx%d", len(names), width, height)
        return _in_child("features", request, tmp)

    features_done = _stage(work_dir, "features", features, extract)

    matcher = params.resolved_matcher(len(photos.names))
    matches = {"features": features_done["fingerprint"], "matcher": matcher}
    if matcher == "sequential":
        matches["overlap"] = params.sequential_overlap
    matches_done = _stage(
        work_dir,
        "matches",
        matches,
        lambda tmp: _in_child("matches", {**request, "features": str(work_dir / "features"), "matcher": matcher}, tmp),
    )

    images_per_camera = [len(n) for n in groups.values()] if params.single_camera else [1]
    refine_pp = params.refine_principal_point and min(images_per_camera) >= params.principal_point_min_images
    if params.refine_principal_point and not refine_pp:
        log.warning(
            "the principal point stays at the image centre: a camera has %d photographs, fewer than "
            "principal_point_min_images=%d",
            min(images_per_camera),
            params.principal_point_min_images,
        )
    mapping = {"matches": matches_done["fingerprint"], "refine_principal_point": refine_pp, "seed": params.seed}
    sparse_done = _stage(
        work_dir,
        "sparse",
        mapping,
        lambda tmp: _in_child("sparse", {**request, "matches": str(work_dir / "matches"), "refine_pp": refine_pp}, tmp),
    )

    counts = sparse_done["counts"]
    registered = set(counts["registered"])
    summary = SfmSummary(
        folder=str(photos.root),
        model_dir=str(work_dir / "sparse" / "0"),
        n_images=len(photos.names),
        n_registered=len(counts["registered"]),
        unregistered=[n for n in photos.names if n not in registered],
        n_points=counts["points"],
        mean_reprojection_error_px=counts["mean_reprojection_error_px"],
        mean_track_length=counts["mean_track_length"],
        cameras=counts["cameras"],
        matcher=matcher,
        refine_principal_point=refine_pp,
        other_models=counts["other_models"],
        times_s={m["stage"]: m["time_s"] for m in (features_done, matches_done, sparse_done)},
        skipped=[m["stage"] for m in (features_done, matches_done, sparse_done) if m.get("skipped")],
    )
    write_summary(work_dir / SUMMARY, asdict(summary))
    for line in summary.log_lines():
        log.info("%s", line)
    if summary.unregistered:
        log.warning("not registered, left out of the layout: %s", ", ".join(summary.unregistered))
    return summary


def write_summary(path: Path, content: dict) -> None:
    """``content`` as JSON at ``path``, atomically."""
    from mvsself.io import atomic_write

    with atomic_write(path, "w") as f:
        json.dump(content, f, indent=2)


# ------------------------------------------------------------------------------------------------- stages


def _stage(work_dir: Path, name: str, params: dict, run: Callable[[Path], dict]) -> dict:
    """Stage ``name``'s marker: the finished one if its fingerprint is ``params``', else made now by ``run``
    into a temporary folder that replaces ``work_dir/name`` (``run`` returns the stage's counts)."""
    final, tmp = work_dir / name, work_dir / f".{name}.tmp"
    fingerprint = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]
    marker = _read_marker(final / MARKER)
    if marker.get("fingerprint") == fingerprint:
        log.info("%s: done by an earlier run (%.1f s then), skipped", name, marker.get("time_s", float("nan")))
        return {**marker, "skipped": True}
    for stale in (tmp, final):
        if stale.exists():
            shutil.rmtree(stale)
    tmp.mkdir(parents=True)
    start = time.perf_counter()
    counts = run(tmp)
    marker = {
        "stage": name,
        "fingerprint": fingerprint,
        "params": params,
        "counts": counts,
        "time_s": time.perf_counter() - start,
    }
    (tmp / MARKER).write_text(json.dumps(marker, indent=2))
    os.replace(tmp, final)
    log.info("%s: %s (%.1f s)", name, _counts_text(counts), marker["time_s"])
    return marker


def _in_child(stage: str, request: dict, tmp: Path) -> dict:
    """The counts of stage ``stage`` run by a fresh Python process into ``tmp`` (the module docstring says
    why); its error, or the signal that ended it, raised here as a ``RuntimeError``."""
    (tmp / REQUEST).write_text(json.dumps({"stage": stage, **request}))
    returncode = subprocess.run([sys.executable, "-m", "mvsself.photos.sfm", str(tmp)], check=False).returncode
    result = _read_marker(tmp / RESULT)
    (tmp / REQUEST).unlink()
    (tmp / RESULT).unlink(missing_ok=True)
    if returncode == 0 and "counts" in result:
        return result["counts"]
    if "error" in result:
        raise RuntimeError(result["error"])
    ended = f"signal {signal.Signals(-returncode).name}" if returncode < 0 else f"exit code {returncode}"
    raise RuntimeError(f"structure from motion's {stage} stage (pycolmap) ended with {ended} in {tmp}")


def _child_main(tmp: Path) -> int:
    """A stage's child process: reads ``tmp/request.json``, runs the stage, writes ``tmp/result.json``."""
    request = json.loads((tmp / REQUEST).read_text())
    params = SfmParams(**request["params"])
    try:
        pycolmap = require_pycolmap()
        if not request["verbose"]:
            pycolmap.logging.minloglevel = max(pycolmap.logging.minloglevel, 2)  # COLMAP's errors only
        pycolmap.set_random_seed(params.seed)
        root, groups = Path(request["root"]), request["groups"]
        n_images = sum(len(names) for _, _, names in groups)
        if request["stage"] == "features":
            counts = _features(pycolmap, root, groups, n_images, params, tmp)
        elif request["stage"] == "matches":
            counts = _matches(pycolmap, Path(request["features"]), request["matcher"], params, tmp)
        else:
            matches, refine_pp = Path(request["matches"]), request["refine_pp"]
            counts = _mapping(pycolmap, root, n_images, matches, params, refine_pp, tmp, request["progress"])
    except Exception as error:  # the caller raises it, with its message
        (tmp / RESULT).write_text(json.dumps({"error": f"{type(error).__name__}: {error}"}))
        return 1
    (tmp / RESULT).write_text(json.dumps({"counts": counts}))
    return 0


def _features(pycolmap, root: Path, groups: list, n_images: int, params: SfmParams, tmp: Path) -> dict:
    database = tmp / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = params.camera_model
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = params.num_threads
    extraction.max_image_size = params.max_image_size
    extraction.sift.max_num_features = params.max_features
    mode = pycolmap.CameraMode.SINGLE if params.single_camera else pycolmap.CameraMode.PER_IMAGE
    for _, _, names in groups:
        pycolmap.extract_features(
            database,
            root,
            image_names=names,
            camera_mode=mode,
            reader_options=reader,
            extraction_options=extraction,
            device=pycolmap.Device.cpu,
        )
    db = pycolmap.Database.open(database)
    try:
        counts = {"images": db.num_images(), "cameras": db.num_cameras(), "keypoints": db.num_keypoints()}
    finally:
        db.close()
    if counts["images"] != n_images:
        raise RuntimeError(f"COLMAP read {counts['images']} of the {n_images} photographs of {root}")
    return counts


def _matches(pycolmap, features: Path, matcher: str, params: SfmParams, tmp: Path) -> dict:
    database = tmp / "database.db"
    shutil.copyfile(features / "database.db", database)
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = params.num_threads
    if matcher == "exhaustive":
        pycolmap.match_exhaustive(database, matching_options=matching, device=pycolmap.Device.cpu)
    else:
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = params.sequential_overlap
        pycolmap.match_sequential(
            database, matching_options=matching, pairing_options=pairing, device=pycolmap.Device.cpu
        )
    db = pycolmap.Database.open(database)
    try:
        return {"pairs": db.num_matched_image_pairs(), "inlier_matches": db.num_inlier_matches()}
    finally:
        db.close()


def _mapping(
    pycolmap, root: Path, n_images: int, matches: Path, params: SfmParams, refine_pp: bool, tmp: Path, progress: bool
) -> dict:
    from tqdm import tqdm

    options = pycolmap.IncrementalPipelineOptions()
    options.ba_refine_principal_point = refine_pp
    options.min_model_size = MIN_IMAGES
    options.num_threads = params.num_threads
    options.random_seed = params.seed
    bar = tqdm(total=n_images, desc="registering", unit="image", disable=not progress)
    models_dir = tmp / "models"
    models_dir.mkdir()
    try:
        models = pycolmap.incremental_mapping(
            matches / "database.db",
            root,
            models_dir,
            options=options,
            initial_image_pair_callback=lambda: bar.update(2),
            next_image_callback=lambda: bar.update(1),
        )
    finally:
        bar.close()
    sizes = {k: m.num_reg_images() for k, m in models.items()}
    if not sizes or max(sizes.values()) < MIN_IMAGES:
        raise RuntimeError(
            f"structure from motion of {root} found no model of {MIN_IMAGES} or more photographs "
            f"(models of {sorted(sizes.values(), reverse=True)}): the photographs share too few matched features"
        )
    best = max(sizes, key=lambda k: (sizes[k], -k))
    model = models[best]
    (tmp / "0").mkdir()
    model.write(tmp / "0")
    shutil.rmtree(models_dir)
    registered = sorted(model.images[i].name for i in model.reg_image_ids())
    cameras = [
        {
            "id": int(cid),
            "model": camera.model.name,
            "width": int(camera.width),
            "height": int(camera.height),
            "params": [float(p) for p in camera.params],
            "images": sum(model.images[i].camera_id == cid for i in model.reg_image_ids()),
        }
        for cid, camera in sorted(model.cameras.items())
    ]
    return {
        "registered": registered,
        "points": int(model.num_points3D()),
        "mean_reprojection_error_px": float(model.compute_mean_reprojection_error()),
        "mean_track_length": float(model.compute_mean_track_length()),
        "cameras": cameras,
        "other_models": sorted((n for k, n in sizes.items() if k != best), reverse=True),
    }


def _read_marker(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _stat(path: Path) -> tuple[int, int]:
    stat = path.stat()
    return stat.st_size, stat.st_mtime_ns


def _counts_text(counts: dict) -> str:
    shown = {k: (len(v) if isinstance(v, list) else v) for k, v in counts.items() if k != "cameras"}
    return ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in shown.items())


# --------------------------------------------------------------------------------------------- comparison


def similarity_umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The similarity ``(s, R, t)`` minimising ``sum |dst - (s R src + t)|^2`` over points ``(N, 3)``, N >= 3
    (Umeyama 1991): a rotation ``R`` ``(3, 3)`` (no reflection), scale ``s``, translation ``t`` ``(3,)``."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    mu_src, mu_dst = src.mean(0), dst.mean(0)
    a, b = src - mu_src, dst - mu_dst
    U, D, Vt = np.linalg.svd(b.T @ a / len(src))
    S = np.eye(3)
    S[2, 2] = np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0
    R = U @ S @ Vt
    scale = float(np.trace(np.diag(D) @ S) / (a**2).sum(1).mean())
    return scale, R, mu_dst - scale * R @ mu_src


@dataclass(frozen=True)
class PoseErrors:
    """Cameras against reference ones after the similarity of their centres (units: the reference's)."""

    rotation_deg: np.ndarray  # (N (N - 1) / 2,) relative-rotation error of every pair of views
    center: np.ndarray  # (N,) distance of each aligned centre from the reference one
    scale: float  # reference units per unit of the estimate

    def as_dict(self, mean_depth: float | None = None) -> dict[str, float]:
        out = {
            "rotation_mean_deg": float(self.rotation_deg.mean()),
            "rotation_max_deg": float(self.rotation_deg.max()),
            "center_mean": float(self.center.mean()),
            "center_max": float(self.center.max()),
        }
        if mean_depth:
            out["center_mean_pct_depth"] = 100 * out["center_mean"] / mean_depth
            out["center_max_pct_depth"] = 100 * out["center_max"] / mean_depth
        return out


def pose_errors(cam_T_world: np.ndarray, ref_cam_T_world: np.ndarray) -> PoseErrors:
    """Estimated world->camera poses ``(N, 4, 4)`` against reference ones ``(N, 4, 4)`` of the same views (N >=
    3, centres not collinear): the estimate's centres aligned to the reference's (:func:`similarity_umeyama`),
    the angle of ``(R_i R_j^T)^T (R*_i R*_j^T)`` for every pair (a similarity changes none of them) and the
    aligned centres' distances."""
    est, ref = np.asarray(cam_T_world, np.float64), np.asarray(ref_cam_T_world, np.float64)
    if est.shape != ref.shape or est.ndim != 3 or len(est) < 3:
        raise ValueError(f"need two (N, 4, 4) pose arrays of N >= 3 views, got {est.shape} and {ref.shape}")
    centers = [np.einsum("nji,nj->ni", T[:, :3, :3], -T[:, :3, 3]) for T in (est, ref)]
    scale, R, t = similarity_umeyama(*centers)
    center = np.linalg.norm(scale * centers[0] @ R.T + t - centers[1], axis=1)
    rel_est = est[:, None, :3, :3] @ np.swapaxes(est[None, :, :3, :3], -1, -2)  # (N, N, 3, 3) R_i R_j^T
    rel_ref = ref[:, None, :3, :3] @ np.swapaxes(ref[None, :, :3, :3], -1, -2)
    i, j = np.triu_indices(len(est), 1)
    diff = np.swapaxes(rel_est[i, j], -1, -2) @ rel_ref[i, j]
    cos = (np.trace(diff, axis1=-2, axis2=-1) - 1) / 2
    sin = np.linalg.norm(diff[:, [2, 0, 1], [1, 2, 0]] - diff[:, [1, 2, 0], [2, 0, 1]], axis=-1) / 2
    return PoseErrors(np.degrees(np.arctan2(sin, cos)), center, scale)  # exact near 0, unlike arccos


if __name__ == "__main__":  # a stage's child process (_in_child)
    sys.exit(_child_main(Path(sys.argv[1])))
