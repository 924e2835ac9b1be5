"""Measures that need no ground truth, for real photographs (DTU scan 24, a user's own scenes).

* **Geometric consistency**: the share of pixels whose depth more than ``n_min`` neighbour views
  agree with (test-time fusion's :class:`~mvsself.recon.filter.ConsistencyFilter`), over every
  pixel and over the object mask's pixels.
* **Photometric re-projection error**: each reference pixel is back-projected with its predicted
  depth, its colour read bilinearly in each of its best source views, and the smallest mean
  absolute RGB difference over those sources kept (the minimum tolerates occlusion, as in
  Monodepth2). Colours are in [0, 1]; pixels whose projection leaves every source are left out.
* **Mask agreement** of a fused cloud: ``mask_inside`` is the share of (point, view) pairs, over
  every view whose image a point projects into, that land inside that view's object mask (an
  object point projects inside the silhouette in every view, occluded or not);
  ``mask_covered`` is the share of mask pixels hit by at least one projected point, averaged
  over views. ``mask_inside`` also counts background the masks leave out (a table, a backdrop),
  so a model that reconstructs more of it scores lower; ``object_inside`` asks only of the points
  fused from object pixels (inside their own view's mask) whether they land inside the masks of
  the *other* views they project into: a wrong depth at the object moves its point off the
  silhouette elsewhere.

Pixel conventions are :mod:`mvsself.geometry.cameras`' (integer pixel centres; projections
round to the nearest centre). Everything runs in float32 torch on the CPU unless a device is given.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from mvsself.geometry.cameras import pixel_to_grid, project, transform_points
from mvsself.geometry.warping import project_depth_hypotheses, relative_pose

Pairs = dict[int, list[tuple[int, float]]]


def resize_mask(mask: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
    """A bool mask at ``(H, W)``: area-averaged, then kept where at least half the area is object."""
    if mask.shape == tuple(size_hw):
        return mask.astype(bool)
    area = cv2.resize(mask.astype(np.float32), (size_hw[1], size_hw[0]), interpolation=cv2.INTER_AREA)
    return area >= 0.5


def consistent_fractions(kept: dict[int, np.ndarray], masks: dict[int, np.ndarray] | None) -> dict[str, float]:
    """``consistent``: kept share of all pixels; ``consistent_in_mask``: of the mask pixels (with masks)."""
    pixels = sum(k.size for k in kept.values())
    out = {"consistent": sum(int(k.sum()) for k in kept.values()) / pixels if pixels else float("nan")}
    if masks:
        inside = sum(int((kept[v] & masks[v]).sum()) for v in kept)
        out["consistent_in_mask"] = inside / max(sum(int(masks[v].sum()) for v in kept), 1)
    return out


def photometric_error(
    image_ref: torch.Tensor,
    depth_ref: torch.Tensor,
    K_ref: torch.Tensor,
    ref_T_world: torch.Tensor,
    images_src: torch.Tensor,
    Ks_src: torch.Tensor,
    srcs_T_world: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel minimum over sources of the mean absolute RGB difference, and where it is defined.

    ``image_ref`` ``(3, H, W)``, ``depth_ref`` ``(H, W)`` (0 = none), ``K_ref`` ``(3, 3)``,
    ``ref_T_world`` ``(4, 4)``; sources ``(N, 3, Hs, Ws)``, ``(N, 3, 3)``, ``(N, 4, 4)``.
    Returns ``error`` ``(H, W)`` (inf where undefined) and ``valid`` ``(H, W)`` bool.
    """
    n = images_src.shape[0]
    height_src, width_src = images_src.shape[-2:]
    src_T_ref = relative_pose(ref_T_world.expand(n, 4, 4), srcs_T_world)
    depth = depth_ref.expand(n, 1, *depth_ref.shape)
    uv, z = project_depth_hypotheses(depth, K_ref.expand(n, 3, 3), Ks_src, src_T_ref)  # (N, 1, H, W, 2)
    u, v = uv[..., 0], uv[..., 1]
    inside = (u >= 0) & (u <= width_src - 1) & (v >= 0) & (v <= height_src - 1) & (z > 0) & (depth > 0)
    grid = pixel_to_grid(uv[:, 0], height_src, width_src).to(images_src.dtype)
    warped = torch.nn.functional.grid_sample(images_src, grid, mode="bilinear", align_corners=False)
    error = (warped - image_ref.unsqueeze(0)).abs().mean(dim=1)  # (N, H, W)
    error = torch.where(inside[:, 0], error, torch.full_like(error, torch.inf))
    best = error.min(dim=0).values
    return best, torch.isfinite(best)


def scene_photometric_errors(
    views: dict,
    pairs: Pairs,
    n_sources: int = 4,
    masks: dict[int, np.ndarray] | None = None,
    device: str | torch.device = "cpu",
) -> dict[str, float]:
    """Mean :func:`photometric_error` over every view's defined pixels (``photo_err``) and, with
    masks, over those inside each view's mask (``photo_err_in_mask``), from one re-projection.

    ``views``: ``{view: ViewPrediction-like}`` with ``depth``, ``image`` ``(H, W, 3)``, ``K``, ``cam_T_world``.
    """
    sums = {"photo_err": [0.0, 0], "photo_err_in_mask": [0.0, 0]}
    as_tensor = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=device)  # noqa: E731
    for v, view in views.items():
        sources = [s for s, _ in pairs.get(v, []) if s in views][:n_sources]
        if not sources:
            continue
        error, valid = photometric_error(
            as_tensor(view.image).permute(2, 0, 1),
            as_tensor(view.depth),
            as_tensor(view.K),
            as_tensor(view.cam_T_world),
            torch.stack([as_tensor(views[s].image).permute(2, 0, 1) for s in sources]),
            torch.stack([as_tensor(views[s].K) for s in sources]),
            torch.stack([as_tensor(views[s].cam_T_world) for s in sources]),
        )
        selections = {"photo_err": valid}
        if masks is not None:
            selections["photo_err_in_mask"] = valid & torch.from_numpy(masks[v]).to(valid.device)
        for name, selected in selections.items():
            sums[name][0] += float(error[selected].double().sum())
            sums[name][1] += int(selected.sum())
    names = ["photo_err"] + (["photo_err_in_mask"] if masks is not None else [])
    return {name: sums[name][0] / sums[name][1] if sums[name][1] else float("nan") for name in names}


def mask_agreement(
    points_world: np.ndarray,
    views: dict,
    masks: dict[int, np.ndarray],
    origins: tuple[np.ndarray, np.ndarray] | None = None,
    device: str | torch.device = "cpu",
    chunk: int = 4_000_000,
) -> dict[str, float]:
    """``mask_inside``, ``mask_covered`` and, given ``origins``, ``object_inside`` (module docstring)
    of ``points_world`` ``(N, 3)``.

    ``origins``: each point's view ``(N,)`` int and whether its pixel is inside that view's mask
    ``(N,)`` bool.
    """
    inside_pairs, seen_pairs, covered = 0, 0, []
    object_inside, object_seen = 0, 0
    for v, view in views.items():
        mask = torch.from_numpy(masks[v]).to(device)
        height, width = mask.shape
        hit = torch.zeros(height * width, dtype=torch.bool, device=device)
        cam_T_world = torch.as_tensor(view.cam_T_world, dtype=torch.float32, device=device)
        K = torch.as_tensor(view.K, dtype=torch.float32, device=device)
        for start in range(0, len(points_world), chunk):
            points = torch.as_tensor(points_world[start : start + chunk], dtype=torch.float32, device=device)
            uv, z = project(transform_points(cam_T_world, points), K)
            j, i = uv[:, 0].round().long(), uv[:, 1].round().long()
            seen = (z > 0) & (j >= 0) & (j < width) & (i >= 0) & (i < height)
            flat = torch.where(seen, i * width + j, 0)
            lands_inside = seen & mask.view(-1)[flat]
            seen_pairs += int(seen.sum())
            inside_pairs += int(lands_inside.sum())
            hit[flat[seen]] = True
            if origins is not None:
                view_of, from_object = (torch.from_numpy(o[start : start + chunk]).to(device) for o in origins)
                elsewhere = seen & from_object & (view_of != v)
                object_seen += int(elsewhere.sum())
                object_inside += int((elsewhere & lands_inside).sum())
        if mask.any():
            covered.append(float((hit.view(height, width) & mask).sum()) / float(mask.sum()))
    out = {
        "mask_inside": inside_pairs / seen_pairs if seen_pairs else float("nan"),
        "mask_covered": float(np.mean(covered)) if covered else float("nan"),
    }
    if origins is not None:
        out["object_inside"] = object_inside / object_seen if object_seen else float("nan")
    return out


def point_origins(
    kept: dict[int, np.ndarray], views: dict, masks: dict[int, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Each fused point's view and whether its pixel is in that view's mask, in the order of
    :func:`mvsself.eval.fusion.fuse_predictions` (views in order, kept pixels with a depth, row-major)."""
    keeps = {v: kept[v] & (views[v].depth > 0) for v in views}
    view_of = np.concatenate([np.full(int(keep.sum()), v) for v, keep in keeps.items()] or [np.zeros(0, int)])
    from_object = np.concatenate([masks[v][keep] for v, keep in keeps.items()] or [np.zeros(0, bool)])
    return view_of, from_object
