"""How close are the cameras of an imported scene to reference cameras of the same photographs?

Reads the scene folder an import wrote (``task=sfm`` / ``task=import_colmap``: ``cams/``, ``views.txt``) and a
folder of reference MVSNet cam files, pairs each view with the reference file of its photograph (by the
photograph's name: ``{stem}_cam.txt``, else ``{int(stem):08d}_cam.txt``), aligns the imported camera centres to
the reference ones by a similarity (Umeyama) and prints the relative-rotation errors of every pair of views
(degrees), the centre errors (reference units, and as % of the mean depth), and the focal lengths' ratio; with
the scene's ``sfm/sfm_summary.json``, the registered count, reprojection error and each stage's time.

    python bench/sfm_accuracy.py data/photos/scan24 ../shared/data/dtu_real/scan24/cams [--json out.json]

The mean depth is the mean over the reference cam files of the middle of their depth ranges, unless
``--mean-depth`` gives it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mvsself.io import read_cam_file
from mvsself.photos.sfm import SUMMARY, pose_errors


def read_views(scene_dir: Path) -> dict[int, str]:
    """view -> photograph name, from the import's ``views.txt``."""
    views = {}
    for line in (scene_dir / "views.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            view, _, name = line.split(" ", 2)
            views[int(view)] = name
    return views


def reference_file(reference_dir: Path, name: str) -> Path:
    stem = Path(name).stem
    path = reference_dir / f"{stem}_cam.txt"
    if not path.is_file() and stem.isdigit():
        path = reference_dir / f"{int(stem):08d}_cam.txt"
    if not path.is_file():
        raise FileNotFoundError(f"no reference cam file for {name} in {reference_dir}")
    return path


def compare(scene_dir: str | Path, reference_dir: str | Path, mean_depth: float | None = None) -> dict:
    """The errors of ``scene_dir``'s cameras against ``reference_dir``'s (the module docstring)."""
    scene_dir, reference_dir = Path(scene_dir), Path(reference_dir)
    views = read_views(scene_dir)
    est = [read_cam_file(scene_dir / "cams" / f"{v:08d}_cam.txt") for v in sorted(views)]
    ref = [read_cam_file(reference_file(reference_dir, views[v])) for v in sorted(views)]
    if mean_depth is None:
        mean_depth = float(np.mean([(c.depth_min + c.depth_max()) / 2 for c in ref]))
    errors = pose_errors(np.stack([c.cam_T_world for c in est]), np.stack([c.cam_T_world for c in ref]))
    focal = np.array([(e.K[0, 0] / r.K[0, 0], e.K[1, 1] / r.K[1, 1]) for e, r in zip(est, ref, strict=True)])
    out = {"views": len(views), "mean_depth": mean_depth, **errors.as_dict(mean_depth)}
    out["focal_ratio_mean"] = float(focal.mean())
    summary = scene_dir / "sfm" / SUMMARY
    if summary.is_file():
        content = json.loads(summary.read_text())
        out.update(
            registered=f"{content['n_registered']}/{content['n_images']}",
            unregistered=content["unregistered"],
            reprojection_error_px=content["mean_reprojection_error_px"],
            points=content["n_points"],
            times_s=content["times_s"],
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scene_dir", type=Path)
    parser.add_argument("reference_dir", type=Path)
    parser.add_argument("--mean-depth", type=float, default=None)
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = parser.parse_args()
    out = compare(args.scene_dir, args.reference_dir, args.mean_depth)
    for key, value in out.items():
        print(f"{key:>24}: {value:.4g}" if isinstance(value, float) else f"{key:>24}: {value}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
