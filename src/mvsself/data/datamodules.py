"""LightningDataModules: DTU (training layout), folders in the test layout (DTU test, Tanks
and Temples, real photographs) and the built-in synthetic data. They differ only in how
scenes are parsed; samples come from one :class:`~mvsself.data.dataset.MVSDataset`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields, replace
from pathlib import Path

import lightning as L
import torch
from torch.utils.data import DataLoader

from mvsself.data.dataset import DepthSource, ImageSet, MVSDataset
from mvsself.data.layouts import (
    DTUTrainingLayout,
    TestLayout,
    dtu_eval_ground_truth,
    parse_dtu_training_scan,
    parse_test_layout_scene,
    read_scan_list,
)
from mvsself.data.synthetic import GeneratorConfig, SyntheticWriter
from mvsself.types import EvalGroundTruth, Scene

SPLITS = ("train", "val", "test")

TANKS_SCENES = {
    "intermediate": ["Family", "Francis", "Horse", "Lighthouse", "M60", "Panther", "Playground", "Train"],
    "advanced": ["Auditorium", "Ballroom", "Courtroom", "Museum", "Palace", "Temple"],
    "training": ["Barn", "Caterpillar", "Church", "Courthouse", "Ignatius", "Meetingroom", "Truck"],
}


def _layout(cls, overrides: dict | None):
    if not overrides:
        return cls()
    known = {f.name for f in fields(cls)}
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {sorted(unknown)}; known: {sorted(known)}")
    return cls(**dict(overrides))


class MVSDataModule(L.LightningDataModule):
    """Shared dataloader logic; subclasses implement :meth:`scenes`.

    ``n_src_views``, ``lights`` and ``depth_source`` are per split (``{train: ..., val: ...,
    test: ...}``) because training (2 sources, every light) and testing (4 sources, one
    light) differ. A split's ``lights: null`` means every lighting the data has.
    """

    all_lights: tuple[int, ...] = (-1,)
    trained_at: tuple[int, int] | None = None  # the training size where the module has no training split

    def __init__(
        self,
        n_src_views: dict[str, int],
        depth_source: dict[str, DepthSource],
        lights: dict[str, Sequence[int] | None] | None = None,
        image_size: Sequence[int] | None = None,
        image_set: ImageSet = "train",
        pseudo_dir: str | None = None,
        batch_size: int = 1,
        num_workers: int = 0,
        intrinsics_size: Sequence[int] | None = None,
        pin_memory: bool | None = None,
    ) -> None:
        super().__init__()
        self.n_src_views, self.depth_source = dict(n_src_views), dict(depth_source)
        lights = lights or {}
        self.lights = {
            split: tuple(self.all_lights if lights.get(split) is None else lights[split]) for split in SPLITS
        }
        self.image_size = tuple(image_size) if image_size is not None else None
        self.image_set, self.pseudo_dir = image_set, pseudo_dir
        self.batch_size, self.num_workers = batch_size, num_workers
        # page-locked batches copy to a GPU faster and asynchronously (None: where CUDA is available)
        self.pin_memory = torch.cuda.is_available() if pin_memory is None else bool(pin_memory)
        self.intrinsics_size = tuple(intrinsics_size) if intrinsics_size is not None else None
        self._datasets: dict[str, MVSDataset] = {}

    def scenes(self, split: str) -> list[Scene]:
        raise NotImplementedError

    def dataset(self, split: str, **overrides) -> MVSDataset:
        """The dataset of a split; ``overrides`` change any :class:`MVSDataset` argument (e.g. for HRR)."""
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        kwargs = dict(
            n_src_views=self.n_src_views[split],
            lights=self.lights[split],
            image_set=self.image_set,
            image_size=self.image_size,
            depth_source=self.depth_source[split],
            pseudo_dir=self.pseudo_dir,
        )
        kwargs.update(overrides)
        return MVSDataset(self.scenes(split), **kwargs)

    def training_size(self) -> tuple[int, int] | None:
        """(width, height) the network trains at: ``image_size``, else the training scenes' own, else (a module
        without a training split, e.g. the unseen scene's) ``trained_at``, set by whoever built it."""
        if self.image_size is not None:
            return self.image_size
        scenes = self.scenes("train")
        return next(iter(scenes[0].views.values())).camera.image_size if scenes else self.trained_at

    def use_pseudo_labels(self, folder: str | Path) -> None:
        """Train on the pseudo labels in ``folder`` from the next training dataloader on."""
        self.pseudo_dir = str(folder)
        self.depth_source["train"] = "pseudo"
        self._datasets.pop("train", None)

    def setup(self, stage: str | None = None) -> None:
        wanted = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}
        for split in wanted.get(stage, SPLITS):
            if split not in self._datasets:
                self._datasets[split] = self.dataset(split)

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        self.setup({"train": "fit", "val": "validate"}.get(split, "test"))
        return DataLoader(
            self._datasets[split],
            batch_size=self.batch_size if split == "train" else 1,
            shuffle=shuffle,
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
            pin_memory=self.pin_memory,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)


class DTUDataModule(MVSDataModule):
    """MVSNet's preprocessed DTU training set (all splits), optionally with test scans
    read from a test-layout folder ``test_root`` (MVSNet's DTU test set).

    Point-cloud ground truth (``Points/stl``, ``ObsMask``) is looked up under ``eval_root``
    (default ``root``) with the training layout's patterns, for test-layout scans too.
    """

    all_lights = tuple(range(7))

    def __init__(
        self,
        root: str,
        scans: dict[str, str | list],
        layout: dict | None = None,
        test_root: str | None = None,
        test_layout: dict | None = None,
        eval_root: str | None = None,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        self.root = Path(root)
        self.eval_root = Path(eval_root) if eval_root else self.root
        self.scan_specs = dict(scans)
        self.layout = _layout(DTUTrainingLayout, layout)
        self.test_root = Path(test_root) if test_root else None
        self.test_layout = _layout(TestLayout, test_layout)
        self._scenes: dict[str, list[Scene]] = {}

    def scenes(self, split: str) -> list[Scene]:
        if split not in self._scenes:
            names = read_scan_list(self.scan_specs[split])
            if split == "test" and self.test_root is not None:
                self._scenes[split] = [
                    replace(
                        parse_test_layout_scene(self.test_root, name, self.test_layout, self.intrinsics_size),
                        eval_gt=dtu_eval_ground_truth(self.eval_root, name, self.layout),
                    )
                    for name in names
                ]
            else:
                self._scenes[split] = [
                    parse_dtu_training_scan(self.root, name, self.lights[split], self.layout, self.intrinsics_size)
                    for name in names
                ]
        return self._scenes[split]


class FolderDataModule(MVSDataModule):
    """Scenes in the MVSNet test layout under one root (``root/{scene}/cams`` ...)."""

    def __init__(self, root: str, scenes: dict[str, list[str]], layout: dict | None = None, **kwargs) -> None:
        super().__init__(**kwargs)
        self.root = Path(root)
        self.scene_names = {split: list(scenes.get(split) or []) for split in SPLITS}
        self.layout = _layout(TestLayout, layout)
        self._scenes: dict[str, list[Scene]] = {}

    def scenes(self, split: str) -> list[Scene]:
        if split not in self._scenes:
            self._scenes[split] = [
                parse_test_layout_scene(self.root, name, self.layout, self.intrinsics_size)
                for name in self.scene_names[split]
            ]
        return self._scenes[split]


class TanksDataModule(FolderDataModule):
    """Tanks and Temples as preprocessed by MVSNet; splits name a scene set or list scenes.

    ``eval_root``: the official ground truth, ``{eval_root}/{scene}/{scene}.ply|.json|_trans.txt``
    (the training set's; the other sets are scored by the benchmark's server). A scene whose cameras are in
    a frame of their own (not the toolbox's COLMAP reconstruction) carries their trajectory as the benchmark
    asks, ``{root}/{scene}/{scene}.log``; the evaluation then aligns by trajectory, with the ground truth's
    ``{scene}_COLMAP_SfM.log``.
    """

    def __init__(self, root: str, scenes: dict[str, str | list[str]], eval_root: str | None = None, **kwargs) -> None:
        self.eval_root = Path(eval_root) if eval_root else None
        resolved = {}
        for split, spec in scenes.items():
            if isinstance(spec, str):
                if spec not in TANKS_SCENES:
                    raise ValueError(f"unknown Tanks and Temples set {spec!r}; expected one of {sorted(TANKS_SCENES)}")
                spec = TANKS_SCENES[spec]
            resolved[split] = list(spec or [])
        super().__init__(root, resolved, **kwargs)

    def scenes(self, split: str) -> list[Scene]:
        fresh = split not in self._scenes
        scenes = super().scenes(split)
        if fresh and self.eval_root is not None:
            scenes = self._scenes[split] = [
                replace(s, eval_gt=EvalGroundTruth(tanks=self.eval_root / s.name, trajectory=self._trajectory(s.name)))
                if (self.eval_root / s.name).is_dir()
                else s
                for s in scenes
            ]
        return scenes

    def _trajectory(self, scene: str) -> Path | None:
        path = Path(self.root) / scene / f"{scene}.log"
        return path if path.is_file() else None


class SyntheticDataModule(DTUDataModule):
    """The built-in synthetic data: the DTU module on a folder that ``prepare_data`` generates if needed."""

    def __init__(self, root: str, generator: GeneratorConfig, **kwargs) -> None:
        if not isinstance(generator, GeneratorConfig):
            generator = GeneratorConfig(**generator)
        self.generator = generator
        self.all_lights = tuple(range(generator.n_lights))
        kwargs.setdefault(
            "scans", {"train": generator.train_scans, "val": generator.val_scans, "test": generator.test_scans}
        )
        kwargs.setdefault("test_root", str(Path(root) / "test"))
        super().__init__(root, **kwargs)

    def prepare_data(self, progress: bool = True) -> dict[str, float]:
        """Generate the dataset unless a complete one with the same parameters is there."""
        writer = SyntheticWriter(self.root, self.generator, progress)
        if writer.is_complete():
            return {"data/scans_generated": 0.0}
        return writer.write()
