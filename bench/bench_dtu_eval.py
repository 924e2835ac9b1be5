"""Time and peak memory of the DTU point-cloud evaluation (``mvsself.eval.dtu``) at DTU scale (not a test).

No real DTU ground truth is needed: the workload is synthesised at the sizes of a DTU scan.

* Ground truth: a Fibonacci lattice on a sphere of radius ``R`` chosen so that ``--n-gt`` points lie
  about 0.2 mm apart (as the STL points, already reduced to 0.2 mm); the ground plane cuts the
  lowest quarter off (``z > -R / 2``); the observability mask is the shell ``|r - R| <= 10 mm`` in
  1 mm voxels, minus the cap ``x > 0.8 R`` (unobserved).
* Estimate: ``--n-est`` points on the same sphere with Gaussian radial noise (``--noise`` mm), a hole
  (the cap ``y > 0.9 R``, to be found by completeness) and 2 % uniform outliers in the bounding box;
  with ``--input-order`` sorted by longitude and reduced in that order (the worst case for the
  chunked reduction: a chunk's points remove each other, so every one is searched).

Prints the seconds of the reduction to 0.2 mm, the GT KD-tree (built once per scan and cached),
accuracy (with the tree of the reduced estimate) and completeness, the scores, and the peak resident
set size of the process (``resource.getrusage``, so it includes the synthesis).

    python bench/bench_dtu_eval.py [--n-gt 2500000] [--n-est 8000000] [--noise 0.15] [--input-order]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from mvsself.eval.dtu import DTUGroundTruth, dtu_distances, dtu_scores
from mvsself.io.dtu_gt import ObsMask


def _fibonacci_sphere(n: int, radius: float) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return radius * np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _ground_truth(n: int) -> DTUGroundTruth:
    radius = float(np.sqrt(n * 0.2**2 / (4 * np.pi)))  # one point per 0.2 x 0.2 mm
    points = _fibonacci_sphere(n, radius)
    res, margin = 1.0, 10.0
    bbox = np.array([[-radius - margin] * 3, [radius + margin] * 3])
    axis = bbox[0, 0] + res * np.arange(int(np.ceil((bbox[1, 0] - bbox[0, 0]) / res)) + 1)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij", sparse=True)
    mask = (np.abs(np.sqrt(x * x + y * y + z * z) - radius) <= margin) & (x <= 0.8 * radius)
    return DTUGroundTruth(points, ObsMask(mask, bbox, res), np.array([0.0, 0.0, 1.0, radius / 2]))


def _estimate(n: int, radius: float, noise: float, rng: np.random.Generator) -> np.ndarray:
    n_out = n // 50
    direction = rng.normal(size=(n - n_out, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    direction = direction[direction[:, 1] <= 0.9]
    surface = direction * (radius + rng.normal(0, noise, (len(direction), 1)))
    outliers = rng.uniform(-radius - 10, radius + 10, (n_out, 3))
    return np.concatenate([surface, outliers])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-gt", type=int, default=2_500_000)
    parser.add_argument("--n-est", type=int, default=8_000_000)
    parser.add_argument("--noise", type=float, default=0.15, help="radial noise std of the estimate, mm")
    parser.add_argument(
        "--input-order",
        action="store_true",
        help="reduce in input order instead of seed 0, the estimate sorted by longitude (coherent, as a fused cloud)",
    )
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    start = time.perf_counter()
    gt = _ground_truth(args.n_gt)
    radius = float(np.linalg.norm(gt.points[0]))
    estimate = _estimate(args.n_est, radius, args.noise, rng)
    if args.input_order:
        estimate = estimate[np.argsort(np.arctan2(estimate[:, 1], estimate[:, 0]))]
    print(
        f"synthesised in {time.perf_counter() - start:.1f} s: GT {len(gt.points):,} points (R = {radius:.1f} mm, "
        f"mask {gt.obs_mask.mask.shape}), estimate {len(estimate):,} points"
    )

    timings: dict[str, float] = {}
    start = time.perf_counter()
    distances = dtu_distances(estimate, gt, seed=None if args.input_order else 0, timings=timings)
    scores = dtu_scores(distances, thresholds=(0.5, 1.0))
    total = time.perf_counter() - start
    print(" ".join(f"{name} {seconds:.1f} s" for name, seconds in timings.items()) + f" | total {total:.1f} s")
    print(
        "  ".join(
            f"{k[4:]} {v:.4f}" if isinstance(v, float) else f"{k[4:]} {v:,}" for k, v in scores.items() if "_" not in k
        )
    )
    print("  ".join(f"{k[4:]} {v:,}" for k, v in scores.items() if k.startswith("pcd/n_")))

    timings = {}
    start = time.perf_counter()
    dtu_distances(estimate, gt, timings=timings)
    print(f"second cloud against the same (cached) GT: {time.perf_counter() - start:.1f} s ({timings})")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux
    print(f"peak RSS {peak:.2f} GiB")


if __name__ == "__main__":
    main()
