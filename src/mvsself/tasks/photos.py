"""``task=sfm`` and ``task=import_colmap``: your own photographs -> one scene of the MVSNet test layout.

``task=sfm``: the folder ``photos.images`` -> structure from motion (:mod:`mvsself.photos.sfm`, into
``photos.work_dir``, default ``<photos.out>/<scene>/sfm``) -> :func:`mvsself.photos.import_colmap` -> the scene
folder ``<photos.out>/<scene>/{cams,images,pair.txt}``, which ``FolderDataModule`` reads (``data.root`` is
``photos.out``). ``task=import_colmap``: an existing COLMAP model ``photos.model`` (a ``sparse/0`` folder, text
or binary) with its photographs ``photos.images`` -> the same. Each logs the command that trains on the result.

Every input is checked before any work (:func:`check_sfm`, :func:`check_import`): the folder and its photographs
(:mod:`mvsself.photos.folder`), the parameters, the output folder (another dataset or import there is refused
unless ``photos.overwrite=true``) and pycolmap (``task=sfm``). A rerun resumes: finished stages are skipped,
a changed parameter redoes its stage and those after it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

log = logging.getLogger(__name__)

SUMMARY = "sfm_summary.json"
TRAIN_SIDE = 160  # the longer side of the training size the next command gives
PHOTOS_TRAIN_SIZE = (160, 120)  # conf/data/photos.yaml's image_size


@dataclass(frozen=True)
class SfmPlan:
    """What ``task=sfm`` was checked to do."""

    photos: Any  # mvsself.photos.folder.PhotoFolder
    params: Any  # mvsself.photos.sfm.SfmParams
    import_params: Any  # mvsself.photos.ImportParams
    out: Path
    scene: str
    work_dir: Path


def scene_name(cfg: DictConfig) -> str:
    """``photos.scene``, else the photographs' folder's name (its parent's when it is called ``images``)."""
    p = cfg.photos
    if p.scene:
        return str(p.scene)
    folder = Path(p.images).resolve()
    return folder.parent.name if folder.name == "images" and folder.parent.name else folder.name


def check_sfm(cfg: DictConfig) -> SfmPlan:
    """Every input of ``task=sfm``, cheapest first, before anything is written: the photographs (>= 3, each
    decodable; other files skipped and logged), the parameters, one layout size, pycolmap, the output folder."""
    from mvsself.photos.folder import check_pycolmap, check_sfm_output, input_error, layout_size, scan_photo_folder

    p = cfg.photos
    if not p.images:
        raise input_error("photos.images", "task=sfm reads a folder of photographs: give photos.images=FOLDER")
    photos = scan_photo_folder(p.images)
    params = _sfm_params(p)
    layout_size(list(photos.by_size()), p.image_size, p.max_side)
    check_pycolmap()
    scene = scene_name(cfg)
    out = Path(p.out)
    work_dir = Path(p.work_dir) if p.work_dir else out / scene / "sfm"
    check_sfm_output(out / scene, photos.root, bool(p.overwrite), work_dir)
    return SfmPlan(photos, params, _import_params(p), out, scene, work_dir)


def check_import(cfg: DictConfig) -> None:
    """The inputs of ``task=import_colmap`` that need no model reading: the model and image folders exist."""
    from mvsself.photos.folder import input_error

    p = cfg.photos
    for key, what in (("model", "a COLMAP sparse model folder (sparse/0)"), ("images", "its photographs' folder")):
        if not p[key]:
            raise input_error(f"photos.{key}", f"task=import_colmap reads {what}: give photos.{key}=FOLDER")
        if not Path(p[key]).is_dir():
            raise FileNotFoundError(f"photos.{key} {p[key]}: no such folder ({what})")


def sfm(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    """A folder of photographs -> structure from motion -> the MVSNet layout (the module docstring)."""
    plan = check_sfm(cfg)
    from mvsself.photos import import_colmap as import_model
    from mvsself.photos.sfm import run_sfm, write_summary

    p = cfg.photos
    summary = run_sfm(plan.photos, plan.work_dir, plan.params, progress=p.progress, verbose=p.verbose)
    metrics.update(
        {
            "sfm/images": summary.n_images,
            "sfm/registered": summary.n_registered,
            "sfm/points": summary.n_points,
            "sfm/reprojection_error_px": summary.mean_reprojection_error_px,
            "sfm/track_length": summary.mean_track_length,
            **{f"time/sfm_{k}_s": v for k, v in summary.times_s.items()},
        }
    )
    start = time.perf_counter()
    # overwrite: check_sfm let only a new folder, this folder's own import or photos.overwrite=true through
    imported = import_model(
        summary.model_dir, plan.photos.root, plan.out, plan.scene, plan.import_params, True, p.progress
    )
    summary.times_s["import"] = time.perf_counter() - start
    content = {**asdict(summary), "layout": _layout(imported)}
    for folder in (plan.work_dir, run_dir):
        write_summary(folder / SUMMARY, content)
    metrics.update(_layout_metrics(imported, summary.times_s["import"]))
    log.info(
        "imported %d views into %s (%dx%d, %d undistorted) in %.1f s; summary: %s",
        imported.n_views,
        imported.scene_dir,
        *imported.image_size,
        imported.n_undistorted,
        summary.times_s["import"],
        plan.work_dir / SUMMARY,
    )
    _log_next_command(plan.out, plan.scene, imported.image_size)


def import_colmap(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    """An existing COLMAP model and its photographs -> the MVSNet layout (the module docstring)."""
    check_import(cfg)
    from mvsself.photos import check_import_inputs
    from mvsself.photos import import_colmap as import_model

    p = cfg.photos
    params = _import_params(p)
    scene = scene_name(cfg)
    check_import_inputs(p.model, p.images, p.out, scene, params, bool(p.overwrite))
    start = time.perf_counter()
    imported = import_model(p.model, p.images, p.out, scene, params, bool(p.overwrite), p.progress)
    metrics.update(_layout_metrics(imported, time.perf_counter() - start))
    log.info("imported %d views of %s into %s", imported.n_views, p.model, imported.scene_dir)
    _log_next_command(Path(p.out), scene, imported.image_size)


def _sfm_params(p: DictConfig):
    from mvsself.photos.folder import input_error
    from mvsself.photos.sfm import SfmParams

    try:
        return SfmParams(
            matcher=p.matcher,
            exhaustive_max_images=p.exhaustive_max_images,
            sequential_overlap=p.sequential_overlap,
            camera_model=p.camera_model,
            single_camera=p.single_camera,
            refine_principal_point=p.refine_principal_point,
            principal_point_min_images=p.principal_point_min_images,
            max_features=p.max_features,
            max_image_size=p.max_image_size,
            seed=p.seed,
            num_threads=p.num_threads,
        )
    except ValueError as error:
        raise input_error("photos", str(error)) from None


def _import_params(p: DictConfig):
    from mvsself.photos import ImportParams
    from mvsself.photos.folder import input_error

    try:
        return ImportParams(
            image_size=None if p.image_size is None else tuple(p.image_size),
            max_side=p.max_side,
            depth_num=p.depth_num,
            n_sources=p.n_sources,
        )
    except ValueError as error:
        raise input_error("photos (photos.image_size, max_side, depth_num, n_sources)", str(error)) from None


def _layout(imported) -> dict:
    return {
        "scene_dir": str(imported.scene_dir),
        "views": imported.n_views,
        "written": imported.n_written,
        "undistorted": imported.n_undistorted,
        "image_size": list(imported.image_size),
    }


def _layout_metrics(imported, seconds: float) -> dict:
    return {
        "layout/views": imported.n_views,
        "layout/points": imported.n_points,
        "layout/undistorted": imported.n_undistorted,
        "layout/scene_dir": str(imported.scene_dir),
        "time/import_s": seconds,
    }


def _log_next_command(out: Path, scene: str, size: tuple[int, int]) -> None:
    """The command that runs the method on the new scene: ``experiment=photos_cpu``, whose data
    (``data=photos``) reads ``<photos.out>/<photos.scene>``, at a training size whose longer side is 160."""
    scale = TRAIN_SIDE / max(size)
    train = [max(8, round(s * scale / 4) * 4) for s in size]  # multiples of 4, the aspect kept
    extra = "" if train == list(PHOTOS_TRAIN_SIZE) else f" data.image_size=[{train[0]},{train[1]}]"
    log.info(
        "next, train on it: python run.py experiment=photos_cpu photos.out=%s photos.scene=%s%s", out, scene, extra
    )
