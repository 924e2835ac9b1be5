"""The stages of a pseudo-label round, each from files to files (paper sec. 3.3, Algorithm 1).

infer (HRR or LRI) -> filter (r_max, n_min) -> fuse (world points) -> surface (Screened
Poisson) -> labels (ray-cast into every view at training resolution). Every stage writes into
its own folder through :class:`~mvsself.pseudo.manifest.StageDir`, one atomically written file
per item, so a killed round resumes where it stopped. File names, per scene ``S``::

    infer/S/{view:08d}_depth.pfm  _conf.pfm  _cam.txt   depth, confidence and the camera they were inferred with
    filter/S/{view:08d}.pfm                            fused depths (0 = filtered out)
    fuse/S.ply                                         points, colours, normals
    surface/S.ply                                      triangle mesh (absent when the scene was skipped)
    labels/S/{view:08d}.pfm                            pseudo labels at training resolution (0 = no label)
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from mvsself.data.dataset import MVSDataset, pseudo_label_path
from mvsself.data.transforms import resize_depth, resize_image
from mvsself.io import atomic_write, read_cam_file, read_image, read_pfm, write_cam_file, write_pfm, write_ply
from mvsself.io.ply import read_ply
from mvsself.models.batch import predict_views
from mvsself.params import Fusion
from mvsself.recon.filter import ConsistencyFilter
from mvsself.recon.fuse import fuse_points, view_points
from mvsself.recon.meshes import read_mesh, write_mesh
from mvsself.recon.render import RaycastScene
from mvsself.recon.surface import EmptyCloudError, PoissonSurface
from mvsself.types import Camera, Scene

log = logging.getLogger(__name__)


def inferred_paths(folder: Path, scene: str, view: int) -> tuple[Path, Path, Path]:
    base = Path(folder) / scene / f"{view:08d}"
    return Path(f"{base}_depth.pfm"), Path(f"{base}_conf.pfm"), Path(f"{base}_cam.txt")


def infer_depths(
    net: torch.nn.Module,
    dataset: MVSDataset,
    out_dir: Path,
    n_levels: int | None,
    autocast: str | None = None,
    progress: bool = True,
    indices: Sequence[int] | None = None,
    num_workers: int | None = None,
) -> dict:
    """Depth, confidence and camera of every reference view of ``dataset`` (one light each), or of its ``indices``;
    ``num_workers`` image-loading processes (``None``: :func:`~mvsself.models.batch.loader_workers`)."""
    indices = range(len(dataset.keys)) if indices is None else indices
    todo = [i for i in indices if not _inferred(out_dir, dataset, i)]
    desc = f"infer {len(todo)} views"
    for sample, out in predict_views(net, dataset, todo, n_levels, autocast, progress, desc, num_workers=num_workers):
        depth_path, conf_path, cam_path = inferred_paths(out_dir, sample["scene"], int(sample["view_ids"][0]))
        if not torch.isfinite(out.depth).all():
            raise FloatingPointError(
                f"{sample['scene']} view {int(sample['view_ids'][0])}: the network gave non-finite depths; "
                "no pseudo label is written from them"
            )
        height, width = out.depth.shape[-2:]
        depth_min, depth_max = float(sample["depth_min"]), float(sample["depth_max"])
        K, cam_T_world = sample["intrinsics"][0].double().numpy(), sample["extrinsics"][0].double().numpy()
        camera = Camera(K, cam_T_world, depth_min, (depth_max - depth_min) / 192, 192, depth_max, (width, height))
        write_cam_file(cam_path, camera)
        write_pfm(conf_path, out.confidence[0].float().cpu().numpy())
        write_pfm(depth_path, out.depth[0].float().cpu().numpy())  # last: its presence marks the view done
    return {"views": len(indices), "inferred": len(todo)}


def _inferred(out_dir: Path, dataset: MVSDataset, i: int) -> bool:
    key = dataset.keys[i]
    return inferred_paths(out_dir, dataset.scenes[key.scene].name, key.ref_view)[0].is_file()


def _load_inferred(folder: Path, scene: str, view: int) -> tuple[np.ndarray, np.ndarray, Camera]:
    depth_path, conf_path, cam_path = inferred_paths(folder, scene, view)
    return read_pfm(depth_path), read_pfm(conf_path), read_cam_file(cam_path)


def filter_depths(
    scene: Scene,
    infer_dir: Path,
    out_dir: Path,
    params: ConsistencyFilter | None,
    device: torch.device,
    views: Sequence[int] | None = None,
) -> dict:
    """Fused depths (0 = filtered out) of every view of ``scene`` or of ``views`` (``params=None``: keep all).

    Reads the inferred maps of those views and of their neighbours only: a view's result is the
    same whichever others are filtered with it -- except with ``params.unique``, where a view
    depends on the views before it, so the whole scene is fused (in view order) and ``views`` is ignored.
    """
    every = sorted(scene.pairs)
    unique = params is not None and params.unique
    views = every if views is None or unique else list(views)
    path = lambda v: out_dir / scene.name / f"{v:08d}.pfm"  # noqa: E731
    todo = [v for v in views if not path(v).is_file()]
    needed = set(every if unique and todo else todo)
    if params is not None:
        for v in list(needed):
            needed.update(params.neighbours(scene.pairs, v, every))
    maps = {}
    for v in sorted(needed):
        depth, confidence, camera = _load_inferred(infer_dir, scene.name, v)
        maps[v] = (depth, camera.K, camera.cam_T_world, confidence)
    if params is None:
        fused = {v: np.where(maps[v][0] > 0, maps[v][0], 0).astype(np.float32) for v in todo}
    elif todo:
        results = params.fuse_scene(maps, scene.pairs, device, every if unique else todo)
        fused = {v: results[v].depth for v in todo}
    else:
        fused = {}
    kept_pixels = total = 0
    for v in views:
        if v in fused:
            write_pfm(path(v), fused[v])
            kept = fused[v] > 0
        else:
            kept = read_pfm(path(v)) > 0
        kept_pixels += int(kept.sum())
        total += kept.size
    return {"kept": kept_pixels, "pixels": total}


def fuse_scene(
    scene: Scene, infer_dir: Path, filter_dir: Path, out_path: Path, fusion: Fusion, image_set: str, light: int
) -> dict:
    """One world-space cloud of ``scene`` from its filtered depth maps, coloured by its images."""

    def views():
        for v in sorted(scene.pairs):
            depth = read_pfm(filter_dir / scene.name / f"{v:08d}.pfm")
            camera = read_cam_file(inferred_paths(infer_dir, scene.name, v)[2])
            images = scene.views[v].hr_images if image_set == "hr" else scene.views[v].images
            image = resize_image(read_image(images[light]), (depth.shape[1], depth.shape[0]))
            yield view_points(depth, depth > 0, camera.K, camera.cam_T_world, image)

    cloud = fuse_points(views, knn=fusion.knn, voxel_size=fusion.voxel_size)
    write_ply(out_path, cloud)
    return {"points": len(cloud.points)}


def surface_scene(cloud_path: Path, out_path: Path, poisson: PoissonSurface) -> dict:
    """Screened Poisson mesh of one scene; a cloud too small for a surface skips the scene."""
    try:
        mesh = poisson(read_ply(cloud_path))
    except EmptyCloudError as error:
        log.warning("%s: no surface (%s); this scene keeps its previous labels", cloud_path.stem, error)
        return {"skipped": str(error)}
    write_mesh(out_path, mesh)
    return {"vertices": len(mesh.vertices), "triangles": len(mesh.triangles)}


def label_scene(
    scene: Scene,
    cameras: dict[int, Camera],
    out_dir: Path,
    mesh_path: Path | None,
    filter_dir: Path,
    previous_labels: Path | None,
) -> dict:
    """Pseudo labels of every view of ``scene`` at its training ``cameras``' sizes.

    From the mesh when there is one (ray cast; no surface or outside the view's depth range =
    no label); without MLF (``mesh_path=None``) the filtered depths resampled to the training
    size; for a skipped scene the previous round's labels, else none.
    """
    raycaster = RaycastScene([read_mesh(mesh_path)]) if mesh_path is not None and mesh_path.is_file() else None
    source = "mesh" if raycaster else "filtered" if mesh_path is None else "previous"
    for v in sorted(scene.pairs):
        path = pseudo_label_path(out_dir, scene.name, v)
        if path.is_file():
            continue
        camera = cameras[v]
        width, height = camera.image_size
        if raycaster is not None:
            depth_range = (camera.depth_min, camera.depth_max())
            label = raycaster.render_depth(camera.K, camera.cam_T_world, width, height, depth_range)
        elif source == "filtered":
            label = resize_depth(read_pfm(filter_dir / scene.name / f"{v:08d}.pfm"), (width, height))
        else:
            previous = pseudo_label_path(previous_labels, scene.name, v) if previous_labels else None
            if previous is not None and previous.is_file():
                with atomic_write(path) as f:
                    f.write(previous.read_bytes())
                continue
            label = np.zeros((height, width), np.float32)
        write_pfm(path, label.astype(np.float32))
    return {"source": source}
