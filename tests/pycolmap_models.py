"""COLMAP models written by pycolmap's own writer, for the tests, in a process of their own.

Run as ``python tests/pycolmap_models.py '<json request>'`` (``support.pycolmap_models`` does): never import
pycolmap into a process that holds torch (``mvsself.photos.sfm``'s docstring says why). Two requests:

``{"make": {...}, "out": {"<folder>": ["text" | "binary", ...]}}``
    a model of one camera per model in ``make["models"]``, ``n_images`` images with poses and keypoints,
    points with tracks (drawn from ``seed``), written to each folder in the kinds listed; prints what pycolmap
    holds (cameras, images, points) as JSON, floats exactly (JSON keeps a float's repr).
``{"to_binary": "<text model folder>", "out": "<folder>"}``
    the model read and written again as binary.
"""

import json
import sys

import numpy as np
import pycolmap

# Plausible parameters of the supported models (COLMAP's order, pixel centres at +0.5); the others keep
# pycolmap's defaults.
PARAMS = {
    "SIMPLE_PINHOLE": [300.5, 320.25, 240.75],
    "PINHOLE": [301.0, 305.5, 319.0, 241.0],
    "SIMPLE_RADIAL": [302.0, 320.0, 240.0, -0.0123456789],
    "RADIAL": [303.0, 321.0, 239.0, -0.02, 0.003],
    "OPENCV": [304.0, 306.0, 318.5, 242.5, -0.03, 0.004, 0.0005, -0.0007],
    "FULL_OPENCV": [305.0, 307.0, 317.5, 243.5, -0.04, 0.005, 0.0006, -0.0008, 0.0001, 0.01, -0.002, 0.0003],
}
NAMES = ["b.png", "a.png", "sub dir/c 3.jpg", "d.JPG", "e.png"]


def make(models, n_images=5, n_keypoints=12, seed=0):
    rng = np.random.default_rng(seed)
    rec = pycolmap.Reconstruction()
    for k, model in enumerate(models, start=1):
        camera = pycolmap.Camera.create_from_model_name(k + 6, model, 300.0, 640 + k, 480 - k)
        camera.params = PARAMS.get(model, camera.params)
        rec.add_camera_with_trivial_rig(camera)
    camera_ids = sorted(rec.cameras)
    for i in range(n_images):
        keypoints = rng.uniform(0, 480, (n_keypoints, 2))
        image = pycolmap.Image(
            name=NAMES[i], keypoints=keypoints, camera_id=camera_ids[i % len(camera_ids)], image_id=10 + i
        )
        quat = rng.normal(size=4)
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(quat / np.linalg.norm(quat)), rng.normal(size=3))
        rec.add_image_with_trivial_frame(image, pose)
    image_ids = sorted(rec.images)
    for k in range(n_keypoints - 3):  # the last keypoints keep no 3D point
        track = pycolmap.Track()
        for image_id in rng.choice(image_ids, size=int(rng.integers(2, len(image_ids) + 1)), replace=False):
            track.add_element(int(image_id), k)
        point_id = rec.add_point3D(rng.normal(size=3), track, rng.integers(0, 256, 3).astype(np.uint8))
        rec.points3D[point_id].error = 0.125 * k
    return rec


def held(rec) -> dict:
    """What the model holds, as JSON-ready lists (the quaternion in pycolmap's x, y, z, w order)."""
    images = {}
    for image_id, image in rec.images.items():
        pose = image.cam_from_world()
        images[image_id] = {
            "name": image.name,
            "camera_id": image.camera_id,
            "quat_xyzw": pose.rotation.quat.tolist(),
            "R": pose.rotation.matrix().tolist(),
            "t": pose.translation.tolist(),
            "cam_T_world": pose.matrix().tolist(),
            "xys": [p.xy.tolist() for p in image.points2D],
            "point3D_ids": [p.point3D_id if p.has_point3D() else -1 for p in image.points2D],
        }
    cameras = {
        camera_id: {"model": c.model_name, "width": c.width, "height": c.height, "params": c.params.tolist()}
        for camera_id, c in rec.cameras.items()
    }
    points = {
        point_id: {
            "xyz": p.xyz.tolist(),
            "rgb": p.color.tolist(),
            "error": p.error,
            "image_ids": [e.image_id for e in p.track.elements],
            "point2D_idxs": [e.point2D_idx for e in p.track.elements],
        }
        for point_id, p in rec.points3D.items()
    }
    return {"cameras": cameras, "images": images, "points": points}


def main(request: dict) -> dict:
    if "to_binary" in request:
        pycolmap.Reconstruction(request["to_binary"]).write_binary(request["out"])
        return {}
    rec = make(**request["make"])
    for folder, kinds in request["out"].items():
        for kind in kinds:
            (rec.write_text if kind == "text" else rec.write_binary)(folder)
    return held(rec)


if __name__ == "__main__":
    print(json.dumps(main(json.loads(sys.argv[1]))))
