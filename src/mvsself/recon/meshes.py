"""Triangle meshes as plain arrays, and the few primitives the synthetic scenes are built from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d


@dataclass
class Mesh:
    vertices: np.ndarray  # (N, 3) float64, world coordinates
    triangles: np.ndarray  # (M, 3) int32, counter-clockwise seen from outside

    def transformed(self, world_T_obj: np.ndarray) -> Mesh:
        return Mesh(self.vertices @ world_T_obj[:3, :3].T + world_T_obj[:3, 3], self.triangles)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3): min and max corner."""
        return np.stack([self.vertices.min(0), self.vertices.max(0)])


def _from_legacy(mesh: o3d.geometry.TriangleMesh) -> Mesh:
    return Mesh(np.asarray(mesh.vertices, dtype=np.float64).copy(), np.asarray(mesh.triangles, dtype=np.int32).copy())


def primitive(kind: str, size: tuple[float, float, float], resolution: int = 48) -> Mesh:
    """A closed primitive in its own frame, centred on the z axis, resting on z = 0.

    ``size`` is the (x, y, z) extent; spheres, cones, cylinders and tori use ``size[0]`` as
    the diameter and ``size[2]`` as the height.
    """
    sx, sy, sz = size
    if kind == "box":
        mesh = o3d.geometry.TriangleMesh.create_box(sx, sy, sz)
        mesh.translate((-sx / 2, -sy / 2, 0))
    elif kind == "sphere":
        mesh = o3d.geometry.TriangleMesh.create_sphere(sx / 2, resolution=resolution // 2)
        mesh.translate((0, 0, sx / 2))
    elif kind == "cylinder":
        mesh = o3d.geometry.TriangleMesh.create_cylinder(sx / 2, sz, resolution=resolution, split=4)
        mesh.translate((0, 0, sz / 2))
    elif kind == "cone":
        mesh = o3d.geometry.TriangleMesh.create_cone(sx / 2, sz, resolution=resolution, split=4)
    elif kind == "torus":
        tube = sz / 2
        mesh = o3d.geometry.TriangleMesh.create_torus(sx / 2 - tube, tube, resolution, resolution // 2)
        mesh.translate((0, 0, tube))
    else:
        raise ValueError(f"unknown primitive {kind!r}; expected box, sphere, cylinder, cone or torus")
    return _from_legacy(mesh)
