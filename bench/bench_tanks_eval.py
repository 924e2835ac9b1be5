"""Time and peak memory of the Tanks and Temples evaluation (``mvsself.eval.tanks``) on a synthetic scene (not a test).

No real ground truth is needed: a scene of Barn's size is synthesised.

* Ground truth: ``--n-gt`` points on a bumpy height field over a 20 x 20 m square (about 1 cm apart
  at the default), in the GT frame; the crop volume is the square minus a 2 m margin, ``|z| <= 3``.
* Reconstruction: ``--n-rec`` points on the same surface with Gaussian noise (``--noise`` m) along z,
  a hole (``x > 6 m``, to be found by recall) and 2 % uniform outliers, given in a "COLMAP" frame
  (``gt_T_colmap``: scale 0.5, a rotation, a translation) plus a 1 cm / 0.2 degree misalignment for
  the ICP refinement to remove.

Prints the seconds of the refinement (three ICPs), the GT voxel grid + KD-tree (built once per scene
and cached), precision and recall, the scores, and the peak resident set size of the process
(``resource.getrusage``, so it includes the synthesis).

    python bench/bench_tanks_eval.py [--n-gt 4000000] [--n-rec 3000000] [--noise 0.003] [--no-refine]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from mvsself.eval.tanks import TanksGroundTruth, tanks_distances, tanks_scores
from mvsself.recon.registration import CropVolume, transform_points

SIZE = 20.0  # metres


def _height(xy: np.ndarray) -> np.ndarray:
    return 0.5 * np.sin(xy[:, 0] / 2.0) * np.cos(xy[:, 1] / 3.0) + 0.2 * np.sin(xy[:, 0] + xy[:, 1])


def _surface(n: int, rng: np.random.Generator) -> np.ndarray:
    xy = rng.uniform(-SIZE / 2, SIZE / 2, (n, 2))
    return np.concatenate([xy, _height(xy)[:, None]], axis=1)


def _rigid(axis, degrees: float, t, scale: float = 1.0) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.deg2rad(degrees)
    T = np.eye(4)
    T[:3, :3] = scale * (np.eye(3) + np.sin(a) * skew + (1 - np.cos(a)) * skew @ skew)
    T[:3, 3] = t
    return T


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-gt", type=int, default=4_000_000)
    parser.add_argument("--n-rec", type=int, default=3_000_000)
    parser.add_argument("--noise", type=float, default=0.003)
    parser.add_argument("--threshold", type=float, default=0.01, help="dTau, m (Barn's)")
    parser.add_argument("--no-refine", action="store_true")
    args = parser.parse_args()
    rng = np.random.default_rng(0)

    start = time.perf_counter()
    margin = SIZE / 2 - 2.0
    polygon = np.array([[-margin, -margin, 0], [margin, -margin, 0], [margin, margin, 0], [-margin, margin, 0]])
    gt_T_colmap = _rigid([0, 0, 1], 40.0, [3.0, -1.0, 0.5], scale=0.5)
    gt = TanksGroundTruth("Synthetic", _surface(args.n_gt, rng), CropVolume("Z", -3.0, 3.0, polygon), gt_T_colmap)
    n_out = args.n_rec // 50
    surface = _surface(args.n_rec - n_out, rng)
    surface = surface[surface[:, 0] <= 6.0]
    surface[:, 2] += rng.normal(0, args.noise, len(surface))
    outliers = rng.uniform([-SIZE / 2, -SIZE / 2, -2.0], [SIZE / 2, SIZE / 2, 2.0], (n_out, 3))
    misaligned_T_gt = _rigid([1, 2, 3], 0.2, [0.01, -0.005, 0.008])
    points_gt = transform_points(misaligned_T_gt, np.concatenate([surface, outliers]))
    points_colmap = transform_points(np.linalg.inv(gt_T_colmap), points_gt)
    sizes = f"GT {len(gt.points):,}, reconstruction {len(points_colmap):,}"
    print(f"synthesis: {time.perf_counter() - start:.1f} s  ({sizes})")

    timings: dict[str, float] = {}
    start = time.perf_counter()
    distances = tanks_distances(points_colmap, gt, threshold=args.threshold, refine=not args.no_refine, timings=timings)
    total = time.perf_counter() - start
    scores = tanks_scores(distances)
    for name, seconds in timings.items():
        print(f"{name:>10}: {seconds:6.2f} s")
    print(f"{'total':>10}: {total:6.2f} s")
    residual = np.linalg.norm(distances.gt_T_world @ np.linalg.inv(gt_T_colmap) @ misaligned_T_gt - np.eye(4))
    print(f"alignment error after refinement (Frobenius): {residual:.2e}")
    print({key: round(value, 4) if isinstance(value, float) else value for key, value in scores.items()})
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    print(f"peak RSS: {peak:.0f} MiB")


if __name__ == "__main__":
    main()
