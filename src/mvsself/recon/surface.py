"""Screened Poisson surface reconstruction (Kazhdan and Hoppe 2013, Open3D's implementation).

Every parameter is passed to Open3D; vertices whose Poisson density (how many samples
support them) is below the ``density_quantile`` of all densities are trimmed with their
triangles, which removes the surface Poisson invents far from the data (the reference
pipeline trimmed the lowest 5 %). ``max_distance`` (scene units, off by default) also removes
every vertex farther than that from the nearest input point: the sheets Poisson stretches across
holes and around the scene, which density alone leaves in where many points are near. Given in the
scene's depth intervals (``unit="interval"``), :meth:`~mvsself.params.PoissonParams.for_scene` gives a
scene's surface in its scene units. Every other parameter is relative to the samples' bounding cube
(Poisson solves in a unit cube), so a scene scaled by ``s`` gets its surface scaled by ``s``.
"""

from __future__ import annotations

import numpy as np

from mvsself.dist import cpus_per_rank
from mvsself.io.ply import PointCloud
from mvsself.params import PoissonParams
from mvsself.recon.meshes import Mesh
from mvsself.recon.open3d_lazy import o3d


class EmptyCloudError(ValueError):
    """Too few points to reconstruct a surface from."""


class PoissonSurface(PoissonParams):
    """Screened Poisson with the parameters of :class:`~mvsself.params.PoissonParams`."""

    def threads(self) -> int:
        """The ``n_threads`` Open3D is given (``"per_rank"`` resolved here, at run time)."""
        return cpus_per_rank() if self.n_threads == "per_rank" else int(self.n_threads)

    def __call__(self, cloud: PointCloud) -> Mesh:
        if self.unit != "scene":
            raise ValueError(f"max_distance is in {self.unit} units: surface with for_scene(interval)")
        if len(cloud.points) < self.min_points:
            raise EmptyCloudError(f"{len(cloud.points)} points, at least {self.min_points} needed for a surface")
        if cloud.normals is None:
            raise ValueError("Screened Poisson needs oriented normals")
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(cloud.points, np.float64)))
        pcd.normals = o3d.utility.Vector3dVector(np.asarray(cloud.normals, np.float64))
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
                pcd,
                depth=self.depth,
                scale=self.scale,
                linear_fit=self.linear_fit,
                n_threads=self.threads(),
                samples_per_node=self.samples_per_node,
                point_weight=self.point_weight,
            )
        densities = np.asarray(densities)
        if self.density_quantile > 0 and len(densities):
            mesh.remove_vertices_by_mask(densities < np.quantile(densities, self.density_quantile))
        if self.max_distance is not None and len(mesh.vertices):
            vertices = o3d.geometry.PointCloud(mesh.vertices)
            distance = np.asarray(vertices.compute_point_cloud_distance(pcd))
            mesh.remove_vertices_by_mask(distance > self.max_distance)
        vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
        if len(triangles) == 0:
            raise EmptyCloudError(f"Poisson made no surface from {len(cloud.points)} points")
        return Mesh(vertices.copy(), triangles.astype(np.int32))
