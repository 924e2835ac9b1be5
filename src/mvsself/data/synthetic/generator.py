"""The built-in synthetic dataset: procedural scenes written in exactly the DTU layouts.

For every scan: images under every lighting condition at training resolution and at
``hr_factor`` times that (for HRR), exact ground-truth depth from ray casting, and
DTU-style evaluation ground truth (surface points, observability mask, ground plane).
Test scans are also written in the MVSNet test layout, with each view's object mask (every surface but the
ground). All scans share one camera rig
and one ``pair.txt``, as in DTU.

Writing is resumable: each file is written atomically, each finished scan leaves a marker,
and a rerun with the same parameters skips finished scans. A folder holding data made
with other parameters is refused, never overwritten.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import scipy.ndimage
import torch
from tqdm import tqdm

from mvsself.data.layouts import DTUTrainingLayout, TestLayout
from mvsself.data.synthetic.rig import cap_positions, look_at
from mvsself.data.synthetic.scene import GROUND, Light, SceneObject, compose_scene, make_lights
from mvsself.data.synthetic.textures import load_texture_photo
from mvsself.data.transforms import resize_image
from mvsself.geometry.cameras import scale_intrinsics
from mvsself.geometry.view_selection import view_selection_scores
from mvsself.io import (
    ObsMask,
    PointCloud,
    atomic_write,
    exclusive_lock,
    write_cam_file,
    write_image,
    write_obs_mask,
    write_pair_file,
    write_pfm,
    write_plane,
    write_ply,
)
from mvsself.params import FORMAT_VERSION, GeneratorConfig
from mvsself.recon.render import MISS, Hits, RaycastScene
from mvsself.types import Camera

MANIFEST = "synthetic_manifest.json"


@dataclass
class Rig:
    cameras: list[Camera]  # at training resolution
    lights: list[Light]
    pairs: dict[int, list[tuple[int, float]]]


def build_rig(cfg: GeneratorConfig) -> Rig:
    rng = np.random.default_rng(cfg.seed)
    target = np.array([0.0, 0.0, cfg.max_height / 4])
    centers = cap_positions(
        cfg.n_views, cfg.distance, cfg.elevation_deg, cfg.azimuth_span_deg, target, rng, cfg.position_jitter
    )
    width, height = cfg.image_size
    f = width / 2 / math.tan(math.radians(cfg.fov_deg) / 2)
    K = np.array([[f, 0, width / 2 - 0.5], [0, f, height / 2 - 0.5], [0, 0, 1]])
    half = cfg.ground_size / 2
    corners = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (0.0, cfg.max_height)])
    cameras = []
    for center in centers:
        cam_T_world = look_at(center, target, np.array([0.0, 0.0, 1.0]))
        depths = (corners @ cam_T_world[:3, :3].T + cam_T_world[:3, 3])[:, 2]
        d_min, d_max = math.floor(0.95 * depths.min()), math.ceil(1.05 * depths.max())
        cameras.append(Camera(K, cam_T_world, float(d_min), (d_max - d_min) / 192, 192, float(d_max), (width, height)))

    # MVSNet-style view selection on points spread over the working volume.
    n_points = 3000
    radius = cfg.object_radius * np.sqrt(rng.random(n_points))
    phi = rng.uniform(0, 2 * np.pi, n_points)
    points = np.stack([radius * np.cos(phi), radius * np.sin(phi), rng.uniform(0, cfg.max_height / 2, n_points)], 1)
    visible = np.zeros((len(cameras), n_points), dtype=bool)
    for i, cam in enumerate(cameras):
        p = points @ cam.cam_T_world[:3, :3].T + cam.cam_T_world[:3, 3]
        uv = p @ K.T
        u, v = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
        visible[i] = (p[:, 2] > 0) & (u >= -0.5) & (u <= width - 0.5) & (v >= -0.5) & (v <= height - 0.5)
    scores = view_selection_scores(centers, points, visible)
    pairs = {
        i: [(int(j), float(scores[i, j])) for j in np.argsort(-scores[i], kind="stable")[: cfg.n_pair_sources]]
        for i in range(len(cameras))
    }
    return Rig(cameras, make_lights(rng, cfg.n_lights), pairs)


def scan_objects(cfg: GeneratorConfig, scan: int, photos: Sequence[np.ndarray] = ()) -> list[SceneObject]:
    """Scan ``scan``'s objects, the ground first, as the generator renders them (seeded by ``[cfg.seed, scan]``;
    ``photos``: ``cfg.texture_photos`` read)."""
    return compose_scene(np.random.default_rng([cfg.seed, scan]), cfg, photos)


def objects_seen(hits: Hits) -> np.ndarray:
    """The pixels of ``hits`` on an object: every surface but the ground (the test layout's object masks)."""
    return (hits.geometry_ids != MISS) & (hits.geometry_ids != GROUND)


def shade(hits: Hits, objects: list[SceneObject], lights: list[Light], raycaster: RaycastScene) -> list[np.ndarray]:
    """Linear RGB ``(H, W, 3)`` per light: albedo x (ambient + Lambert with cast shadows) + Blinn-Phong."""
    hit = hits.geometry_ids != MISS
    points, ids = hits.points[hit], hits.geometry_ids[hit]
    view = -hits.ray_dirs[hit]
    normals = hits.normals[hit]
    normals = np.where((np.sum(normals * view, -1) < 0)[:, None], -normals, normals)  # face the camera
    albedo = np.zeros_like(points)
    specular = np.zeros(len(points))
    shininess = np.ones(len(points))
    for index, obj in enumerate(objects):
        sel = ids == index
        if sel.any():
            albedo[sel] = obj.material.albedo(points[sel], normals[sel])
            specular[sel] = obj.material.specular
            shininess[sel] = obj.material.shininess
    eps = 1e-3 * float(np.abs(points).max() + 1)
    images = []
    for light in lights:
        direction = np.broadcast_to(light.direction, points.shape)
        lit = ~raycaster.occluded(points + eps * normals, direction)
        diffuse = np.clip(normals @ light.direction, 0, None) * lit
        halfway = view + light.direction
        halfway /= np.linalg.norm(halfway, axis=-1, keepdims=True)
        highlight = specular * np.clip(np.sum(normals * halfway, -1), 0, None) ** shininess * lit
        radiance = albedo * (light.ambient + diffuse[:, None] * light.color) + highlight[:, None] * light.color
        image = np.zeros(hits.points.shape)
        image[hit] = radiance
        images.append(image)
    return images


def _observability(points: np.ndarray, resolution: float) -> ObsMask:
    bbox = np.stack([points.min(0) - 2 * resolution, points.max(0) + 2 * resolution])
    shape = np.ceil((bbox[1] - bbox[0]) / resolution).astype(int) + 1
    mask = np.zeros(shape, dtype=bool)
    idx = np.round((points - bbox[0]) / resolution).astype(int)
    mask[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return ObsMask(scipy.ndimage.binary_dilation(mask, iterations=1), bbox, resolution)


def _voxel_downsample(points: np.ndarray, spacing: float) -> np.ndarray:
    """One point (the first) per occupied voxel of side ``spacing``."""
    cells = np.floor(points / spacing).astype(np.int64)
    cells -= cells.min(0)
    extent = cells.max(0) + 1
    keys = (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]
    _, first = np.unique(keys, return_index=True)
    return points[np.sort(first)]


class SyntheticWriter:
    """Writes one dataset folder; see the module docstring for what and how."""

    def __init__(self, root: str | Path, cfg: GeneratorConfig, progress: bool = True) -> None:
        self.root, self.cfg, self.progress = Path(root), cfg, progress
        self.train_layout, self.test_layout = DTUTrainingLayout(), TestLayout()
        self.test_root = self.root / "test"
        self.photos: list[np.ndarray] = []  # cfg.texture_photos, read when writing

    def _done_marker(self, scan: int) -> Path:
        return self.root / ".synthetic_done" / f"scan{scan}.{self.cfg.fingerprint()}"

    def is_complete(self) -> bool:
        manifest = self.root / MANIFEST
        if not manifest.is_file():
            return False
        data = json.loads(manifest.read_text())
        return data.get("fingerprint") == self.cfg.fingerprint() and data.get("complete", False)

    def _check_manifest(self) -> None:
        manifest = self.root / MANIFEST
        if manifest.is_file():
            content = json.loads(manifest.read_text())
            found = content.get("fingerprint")
            if content.get("format", FORMAT_VERSION) != FORMAT_VERSION:
                raise FileExistsError(
                    f"{self.root} holds synthetic data of an earlier format ({content.get('format')}, now "
                    f"{FORMAT_VERSION}: params.py says what changed); delete that folder to generate it again"
                )
            if found != self.cfg.fingerprint():
                raise FileExistsError(
                    f"{self.root} holds a synthetic dataset made with other parameters (fingerprint {found}, "
                    f"now {self.cfg.fingerprint()}); choose another data.root or delete that folder"
                )
        elif self.root.exists() and any(p.name != ".synthetic.lock" for p in self.root.iterdir()):
            raise FileExistsError(
                f"{self.root} exists and is not a synthetic dataset folder; refusing to write into it"
            )

    def _write_manifest(self, complete: bool, timings: dict | None = None) -> None:
        content = {
            "fingerprint": self.cfg.fingerprint(),
            "format": FORMAT_VERSION,
            "complete": complete,
            "generator": asdict(self.cfg),
            "timings_s": timings or {},
        }
        with atomic_write(self.root / MANIFEST, "w") as f:
            json.dump(content, f, indent=2)

    def write(self) -> dict[str, float]:
        """Generate everything not yet generated; returns ``{"time/generate_s": ..., ...}``."""
        self.root.mkdir(parents=True, exist_ok=True)
        with exclusive_lock(self.root / ".synthetic.lock", f"generating synthetic data in {self.root}"):
            return self._write_locked()

    def _write_locked(self) -> dict[str, float]:
        start = time.perf_counter()
        self._check_manifest()
        self.photos = [load_texture_photo(name) for name in self.cfg.texture_photos]
        self._write_manifest(complete=False)
        rig = build_rig(self.cfg)
        self._write_shared(rig)
        todo = [s for s in self.cfg.all_scans if not self._done_marker(s).is_file()]
        bar = tqdm(total=len(todo) * self.cfg.n_views, desc="synthetic views", unit="view", disable=not self.progress)
        for scan in todo:
            self._write_scan(scan, rig, bar)
        bar.close()
        elapsed = time.perf_counter() - start
        self._write_manifest(complete=True, timings={"last_run": elapsed})
        return {
            "time/generate_s": elapsed,
            "data/scans": float(len(self.cfg.all_scans)),
            "data/scans_generated": float(len(todo)),
            "data/views_per_scan": float(self.cfg.n_views),
        }

    def _write_shared(self, rig: Rig) -> None:
        for v, camera in enumerate(rig.cameras):
            write_cam_file(self.train_layout.path(self.root, "cams", "scan0", v), camera)
        write_pair_file(self.train_layout.path(self.root, "pairs", "scan0"), rig.pairs)
        for split, scans in (
            ("train", self.cfg.train_scans),
            ("val", self.cfg.val_scans),
            ("test", self.cfg.test_scans),
        ):
            with atomic_write(self.root / "lists" / f"{split}.txt", "w") as f:
                f.write("".join(f"scan{s}\n" for s in scans))

    def _write_scan(self, scan: int, rig: Rig, bar: tqdm) -> None:
        cfg, name = self.cfg, f"scan{scan}"
        objects = scan_objects(cfg, scan, self.photos)
        raycaster = RaycastScene([o.mesh for o in objects])
        (w, h), (hw, hh) = cfg.image_size, cfg.hr_size
        ss = cfg.supersample
        is_test = scan in cfg.test_scans
        gt_points = []
        for v, camera in enumerate(rig.cameras):
            K = torch.from_numpy(camera.K)
            K_hr = scale_intrinsics(K, cfg.hr_factor, cfg.hr_factor).numpy()
            K_ss = scale_intrinsics(K, cfg.hr_factor * ss, cfg.hr_factor * ss).numpy()
            hits = raycaster.cast(K_ss, camera.cam_T_world, hw * ss, hh * ss)
            for light, radiance in enumerate(shade(hits, objects, rig.lights, raycaster)):
                noise = np.random.default_rng([cfg.seed, scan, v, light])
                hr = resize_image(radiance.astype(np.float32), (hw, hh))
                lr = resize_image(radiance.astype(np.float32), (w, h))
                hr = hr + noise.normal(0, cfg.noise_std, hr.shape)
                lr = lr + noise.normal(0, cfg.noise_std, lr.shape)
                write_image(self.train_layout.path(self.root, "image", name, v, light), lr)
                write_image(self.train_layout.path(self.root, "hr_image", name, v, light), hr)
                if is_test and light == cfg.test_light:
                    write_image(self.test_layout.path(self.test_root, "image", name, v).with_suffix(".png"), hr)
            depth = raycaster.cast(camera.K, camera.cam_T_world, w, h).depth
            write_pfm(self.train_layout.path(self.root, "depth", name, v), depth)
            hr_hits = raycaster.cast(K_hr, camera.cam_T_world, hw, hh)
            gt_points.append(hr_hits.points[hr_hits.depth > 0])
            if is_test:
                hr_camera = Camera(
                    K_hr,
                    camera.cam_T_world,
                    camera.depth_min,
                    camera.depth_interval,
                    camera.depth_num,
                    camera.depth_max_file,
                    (hw, hh),
                )
                write_cam_file(self.test_layout.path(self.test_root, "cams", name, v), hr_camera)
                write_pfm(self.test_layout.path(self.test_root, "depth", name, v), hr_hits.depth)
                write_image(self.test_layout.path(self.test_root, "mask", name, v), objects_seen(hr_hits))
            bar.update(1)
        if is_test:
            write_pair_file(self.test_layout.path(self.test_root, "pairs", name), rig.pairs)
        points = _voxel_downsample(np.concatenate(gt_points), cfg.gt_point_spacing)
        write_ply(self.train_layout.path(self.root, "points", name), PointCloud(points))
        write_obs_mask(
            self.train_layout.path(self.root, "obs_mask", name), _observability(points, cfg.obs_mask_resolution)
        )
        write_plane(self.train_layout.path(self.root, "plane", name), np.array([0.0, 0.0, 1.0, 2.0]))
        marker = self._done_marker(scan)
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(json.dumps({"objects": [o.name for o in objects], "points": len(points)}))


def generate_dataset(root: str | Path, cfg: GeneratorConfig, progress: bool = True) -> dict[str, float]:
    return SyntheticWriter(root, cfg, progress).write()
