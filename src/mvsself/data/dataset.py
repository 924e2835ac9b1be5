"""One dataset for every layout: scenes in, :class:`~mvsself.types.MVSSample` out."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch.utils.data import Dataset

from mvsself.data.layouts import SINGLE_LIGHT
from mvsself.data.transforms import resize_camera, resize_depth, resize_image, resize_spread
from mvsself.io import MVSFormatError, read_image, read_pfm
from mvsself.types import Camera, MVSSample, Scene, View

DepthSource = Literal["gt", "pseudo", "none"]
ImageSet = Literal["train", "hr"]


@dataclass(frozen=True)
class SampleKey:
    scene: int  # index into the dataset's scenes
    ref_view: int
    light: int


def pseudo_label_path(folder: str | Path, scene: str, view: int) -> Path:
    """Where pseudo labels live: ``{folder}/{scene}/{view:08d}.pfm`` (0 = no label)."""
    return Path(folder) / scene / f"{view:08d}.pfm"


def pseudo_spread_path(folder: str | Path, scene: str, view: int) -> Path:
    """Where the spread of a pseudo label lives, when its labels have one: ``{folder}/{scene}/{view:08d}_spread.pfm``
    (scene units; the data serves it as ``depth_spread``)."""
    return Path(folder) / scene / f"{view:08d}_spread.pfm"


def view_image(
    view: View, light: int, image_set: ImageSet, size: tuple[int, int] | None = None
) -> tuple[np.ndarray, Camera]:
    """``view``'s ``image_set`` image (``train`` or ``hr``) under ``light`` and its camera for that image's size:
    a training image must be the size its cam file says, a high-resolution one may be any size of the same
    aspect ratio. ``size`` (width, height): both resized to it."""
    path = view.image_files(image_set)[light]
    image = read_image(path)
    camera, actual = view.camera, (image.shape[1], image.shape[0])
    if actual != camera.image_size:
        if image_set == "train":
            raise MVSFormatError(
                path,
                f"image is {actual[0]}x{actual[1]}, its scan's images are "
                f"{camera.image_size[0]}x{camera.image_size[1]}",
            )
        camera = resize_camera(camera, actual, source=path)
    if size is not None:
        image, camera = resize_image(image, size), resize_camera(camera, size, source=path)
    return image, camera


def _depth_interval(scene: Scene) -> float:
    """``scene.depth_interval``, or NaN for cam files without a positive one (only a length in intervals needs it,
    and that use says so)."""
    try:
        return scene.depth_interval
    except ValueError:
        return float("nan")


class MVSDataset(Dataset):
    """Reference views with their ``n_src_views`` best source views from ``pair.txt``.

    ``lights``: which lighting conditions to draw samples from (each is its own sample, as
    in MVSNet's DTU training); scenes with a single lighting use it whatever is asked.
    ``image_set``: training-resolution images or the high-resolution ones (HRR).
    ``image_size``: resize everything (images, K, labels) to this (width, height).
    ``depth_source``: the label for the reference view: ground truth, pseudo labels from
    ``pseudo_dir``, or none.
    """

    def __init__(
        self,
        scenes: list[Scene],
        n_src_views: int,
        lights: list[int] | tuple[int, ...] = (SINGLE_LIGHT,),
        image_set: ImageSet = "train",
        image_size: tuple[int, int] | None = None,
        depth_source: DepthSource = "none",
        pseudo_dir: str | Path | None = None,
        ref_views: dict[str, list[int]] | None = None,
    ) -> None:
        if depth_source not in ("gt", "pseudo", "none"):
            raise ValueError(f"depth_source must be 'gt', 'pseudo' or 'none', got {depth_source!r}")
        if depth_source == "pseudo" and pseudo_dir is None:
            raise ValueError("depth_source='pseudo' needs pseudo_dir")
        if image_set not in ("train", "hr"):
            raise ValueError(f"image_set must be 'train' or 'hr', got {image_set!r}")
        self.scenes, self.n_src_views, self.image_set = scenes, n_src_views, image_set
        self.image_size = tuple(image_size) if image_size is not None else None
        self.depth_source, self.pseudo_dir = depth_source, pseudo_dir
        self.keys: list[SampleKey] = []
        self.intervals = [_depth_interval(scene) for scene in scenes]  # each sample's scene_interval
        for index, scene in enumerate(scenes):
            scene_lights = (
                [SINGLE_LIGHT] if scene.lights == [SINGLE_LIGHT] else [l for l in lights if l in scene.lights]
            )
            if not scene_lights:
                raise ValueError(f"{scene.name}: none of the lights {list(lights)} exist (it has {scene.lights})")
            if image_set == "hr" and not all(v.hr_images for v in scene.views.values()):
                raise MVSFormatError(scene.name, "high-resolution images were asked for but the scene has none")
            views = sorted(scene.pairs) if ref_views is None else ref_views.get(scene.name, [])
            for ref in views:
                if len(scene.pairs[ref]) < n_src_views:
                    raise MVSFormatError(
                        scene.name,
                        f"view {ref} has {len(scene.pairs[ref])} source views in pair.txt, {n_src_views} needed",
                    )
                if depth_source == "gt" and scene.views[ref].depth is None:
                    raise MVSFormatError(scene.name, f"depth_source='gt' but view {ref} has no ground-truth depth file")
                self.keys.extend(SampleKey(index, ref, light) for light in scene_lights)

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int) -> MVSSample:
        key = self.keys[i]
        scene = self.scenes[key.scene]
        view_ids = [key.ref_view] + [s for s, _ in scene.pairs[key.ref_view][: self.n_src_views]]
        images, intrinsics, extrinsics = [], [], []
        for v in view_ids:
            image, camera = view_image(scene.views[v], key.light, self.image_set, self.image_size)
            images.append(torch.from_numpy(image).permute(2, 0, 1))
            intrinsics.append(torch.from_numpy(camera.K))
            extrinsics.append(torch.from_numpy(camera.cam_T_world))
        ref_camera = scene.views[key.ref_view].camera
        sample: MVSSample = {
            "images": torch.stack(images).float(),
            "intrinsics": torch.stack(intrinsics).float(),
            "extrinsics": torch.stack(extrinsics).float(),
            "depth_min": torch.tensor(ref_camera.depth_min, dtype=torch.float32),
            "depth_max": torch.tensor(ref_camera.depth_max(), dtype=torch.float32),
            "scene_interval": torch.tensor(self.intervals[key.scene], dtype=torch.float32),
            "view_ids": torch.tensor(view_ids),
            "scene": scene.name,
            "light": torch.tensor(key.light),
        }
        size = (images[0].shape[-1], images[0].shape[-2])
        depth = self._depth(scene, key.ref_view)
        if depth is not None:
            sample["depth"] = torch.from_numpy(resize_depth(depth, size).astype(np.float32))
            sample["depth_mask"] = sample["depth"] > 0
            spread = self._spread(scene, key.ref_view, depth)
            if spread is not None:
                sample["depth_spread"] = torch.from_numpy(resize_spread(spread, depth, size))
        return sample

    def _depth(self, scene: Scene, view: int) -> np.ndarray | None:
        if self.depth_source == "none":
            return None
        path = (
            scene.views[view].depth
            if self.depth_source == "gt"
            else pseudo_label_path(self.pseudo_dir, scene.name, view)
        )
        if path is None or not path.is_file():
            raise MVSFormatError(path or scene.name, f"no {self.depth_source} depth for {scene.name} view {view}")
        depth = read_pfm(path)
        if depth.ndim != 2:
            raise MVSFormatError(path, f"depth maps have one channel, got shape {depth.shape}")
        if (depth < 0).any():
            raise MVSFormatError(path, f"negative depth values (min {depth.min()})")
        return depth

    def _spread(self, scene: Scene, view: int, label: np.ndarray) -> np.ndarray | None:
        """The spread of the pseudo label ``label``, where the round wrote spreads (for every view, or none)."""
        if self.depth_source != "pseudo":
            return None
        path = pseudo_spread_path(self.pseudo_dir, scene.name, view)
        if not path.is_file():
            return None
        spread = read_pfm(path)
        if spread.shape != label.shape or not (spread >= 0).all():
            raise MVSFormatError(
                path, f"expected one finite spread >= 0 per label pixel, shape {label.shape}; got shape {spread.shape}"
            )
        return spread
