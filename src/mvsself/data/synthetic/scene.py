"""Random scene composition: textured solids resting on a textured ground, and the lights."""

from __future__ import annotations

import colorsys
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from mvsself.data.synthetic.textures import PhotoTexture, palette_color, value_noise
from mvsself.recon.meshes import Mesh, primitive

KINDS = ("box", "sphere", "cylinder", "cone", "torus")
GROUND = 0  # the ground's index among a scene's objects


@dataclass
class Material:
    palette: np.ndarray  # (P, 3) linear RGB
    texture_scale: float  # world units per noise feature
    contrast: float  # 1 = full palette range, ~0 = weakly textured
    specular: float  # Blinn-Phong weight
    shininess: float
    seed: int
    photo: PhotoTexture | None = None  # a photograph instead of the noise (the unseen test scene)

    def albedo(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        if self.photo is not None:
            return self.photo.albedo(points, normals)
        t = value_noise(points, self.seed, self.texture_scale)
        t = 0.5 + self.contrast * (t - 0.5) * 2.2  # value noise clusters near 0.5: stretch it
        return palette_color(t, self.palette)


@dataclass
class SceneObject:
    name: str
    mesh: Mesh
    material: Material


@dataclass
class Light:
    direction: np.ndarray  # unit, from the surface towards the light
    color: np.ndarray  # (3,) intensity per channel
    ambient: float


def _random_palette(rng: np.random.Generator, n: int = 3) -> np.ndarray:
    hue = rng.random()
    colors = []
    for _ in range(n):
        h = (hue + rng.normal(0, 0.12)) % 1.0
        s = rng.uniform(0.2, 0.9)
        v = rng.uniform(0.15, 0.95)
        colors.append(colorsys.hsv_to_rgb(h, s, v))
    return np.array(colors)


def _yaw(angle: float, offset: np.ndarray) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = offset
    return T


def compose_scene(rng: np.random.Generator, cfg, photos: Sequence[np.ndarray] = ()) -> list[SceneObject]:
    """Ground (index 0) plus ``cfg.n_objects`` solids placed without overlap inside ``cfg.object_radius``.

    With ``photos`` every surface takes one of them as its texture (:func:`lay_photos`); the geometry, the
    lights and the materials' other properties are those of the same scan without."""
    g = cfg.ground_size
    ground = primitive("box", (g, g, cfg.ground_thickness)).transformed(
        _yaw(0.0, np.array([0, 0, -cfg.ground_thickness]))
    )
    objects = [
        SceneObject(
            "ground",
            ground,
            Material(
                _random_palette(rng, 4),
                rng.uniform(*cfg.texture_scale) * 1.5,
                1.0,
                0.05,
                10.0,
                int(rng.integers(1 << 30)),
            ),
        )
    ]
    n_objects = int(rng.integers(cfg.n_objects[0], cfg.n_objects[1] + 1))
    placed: list[tuple[np.ndarray, float]] = []
    weak_left = max(1, round(cfg.weak_texture_fraction * n_objects)) if cfg.weak_texture_fraction > 0 else 0
    for k in range(200 * n_objects):
        if len(placed) == n_objects:
            break
        kind = KINDS[int(rng.integers(len(KINDS)))]
        sx = rng.uniform(*cfg.object_size)
        sy = rng.uniform(*cfg.object_size) if kind == "box" else sx
        sz = {"torus": sx * rng.uniform(0.25, 0.4), "sphere": sx}.get(kind, sx * rng.uniform(0.5, 1.3))
        sz = min(sz, cfg.max_height)
        radius = 0.5 * math.hypot(sx, sy) * 1.05
        r = max(cfg.object_radius - radius, 0.0) * math.sqrt(rng.random())  # uniform over the disc
        phi = rng.uniform(0, 2 * math.pi)
        center = np.array([r * math.cos(phi), r * math.sin(phi), 0.0])
        if any(np.linalg.norm(center[:2] - c[:2]) < radius + rc for c, rc in placed):
            continue
        placed.append((center, radius))
        weak = weak_left > 0
        weak_left -= int(weak)
        material = Material(
            _random_palette(rng),
            rng.uniform(*cfg.texture_scale),
            cfg.weak_contrast if weak else rng.uniform(0.7, 1.0),
            rng.uniform(0, cfg.specular),
            rng.uniform(8, 40),
            int(rng.integers(1 << 30)),
        )
        mesh = primitive(kind, (sx, sy, sz)).transformed(_yaw(rng.uniform(0, 2 * math.pi), center))
        objects.append(SceneObject(f"{kind}{k}{'_weak' if weak else ''}", mesh, material))
    if len(placed) < n_objects:
        raise RuntimeError(
            f"could not place {n_objects} objects of size {cfg.object_size} within radius {cfg.object_radius}"
        )
    return lay_photos(objects, photos, cfg.photo_texture_scale) if photos else objects


def lay_photos(
    objects: list[SceneObject], photos: Sequence[np.ndarray], scale: tuple[float, float]
) -> list[SceneObject]:
    """Each object textured by one of ``photos`` (in turn), at a scale drawn from ``scale`` (world units a photograph
    pixel) and a random placement; drawn from each material's own seed, so the scene's other draws are unchanged."""
    textured = []
    for index, obj in enumerate(objects):
        rng = np.random.default_rng([obj.material.seed, 1])
        photo = photos[index % len(photos)]
        size = rng.uniform(*scale)
        texture = PhotoTexture(photo, size, rng.uniform(0, size * max(photo.shape), 3), rng.uniform(0, 2 * math.pi))
        textured.append(replace(obj, material=replace(obj.material, photo=texture)))
    return textured


def make_lights(rng: np.random.Generator, n_lights: int) -> list[Light]:
    """Fixed lights of the rig (shared by all scans, like DTU's 7 lighting conditions)."""
    lights = []
    for i in range(n_lights):
        azimuth = math.radians(-70 + 140 * (i + 0.5) / n_lights + rng.normal(0, 8))
        elevation = math.radians(rng.uniform(35, 75))
        direction = np.array(
            [math.sin(azimuth) * math.cos(elevation), -math.cos(azimuth) * math.cos(elevation), math.sin(elevation)]
        )
        warmth = rng.uniform(-0.08, 0.08)
        color = rng.uniform(0.7, 1.15) * np.array([1 + warmth, 1.0, 1 - warmth])
        lights.append(Light(direction, color, rng.uniform(0.12, 0.3)))
    return lights
