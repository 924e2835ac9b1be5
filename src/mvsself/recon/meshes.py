"""Triangle meshes as plain arrays, and the few primitives the synthetic scenes are built from."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mvsself.io import MVSFormatError, atomic_path
from mvsself.recon.open3d_lazy import o3d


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


def write_mesh(path, mesh: Mesh) -> None:
    """A binary PLY triangle mesh, written atomically."""
    legacy = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.triangles)
    )
    with atomic_path(path) as tmp:
        if not o3d.io.write_triangle_mesh(str(tmp), legacy, write_ascii=False, compressed=False):
            raise OSError(f"{path}: Open3D could not write the mesh")


def read_mesh(path) -> Mesh:
    path = Path(path)
    if not path.is_file():
        raise MVSFormatError(path, "file does not exist")
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        legacy = o3d.io.read_triangle_mesh(str(path))
    if len(legacy.triangles) == 0:
        raise MVSFormatError(path, "not a triangle mesh, or a mesh without triangles")
    return _from_legacy(legacy)
