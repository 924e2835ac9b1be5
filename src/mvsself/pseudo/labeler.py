"""One pseudo-label round over the training scenes: the stages of ``stages.py`` in order, resumable.

``PseudoLabeler.run(net, datamodule, round_dir)`` leaves ``round_dir/labels/{scene}/{view:08d}.pfm``
for every training view (the ``pseudo_dir`` the data reads next) and returns the round's
metrics: label coverage and, where ground truth exists, label error (never used for training).

In a distributed run (a process group of several ranks, e.g. under DDP) every rank calls ``run``
and the ranks share each stage's work (:mod:`mvsself.dist`): inference by views (rank 0's
weights on every rank), filtering by views, fusion, surfaces and rendering by scenes. Rank 0
alone opens a stage (removing stale outputs) while the others wait, and finishes it, with the
summary computed once over every rank's results, after all have written theirs; every rank
returns the same ``RoundResult``. The labels are those of one process, bit for bit where the
stages are deterministic (Open3D's Poisson is so only with ``n_threads=1``).
"""

from __future__ import annotations

import hashlib
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mvsself import dist
from mvsself.data.datamodules import MVSDataModule
from mvsself.data.dataset import MVSDataset, pseudo_label_path
from mvsself.data.transforms import resize_camera, resize_depth
from mvsself.eval.depth_metrics import threshold_name
from mvsself.io import read_pfm
from mvsself.params import Inference
from mvsself.pseudo.manifest import StageDir
from mvsself.pseudo.stages import (
    Fusion,
    filter_depths,
    fuse_scene,
    infer_depths,
    inferred_paths,
    label_scene,
    surface_scene,
)
from mvsself.recon.filter import ConsistencyFilter
from mvsself.recon.surface import PoissonSurface
from mvsself.types import Camera, Scene

log = logging.getLogger(__name__)


@dataclass
class RoundResult:
    labels_dir: Path
    metrics: dict[str, float] = field(default_factory=dict)


def weights_fingerprint(net: torch.nn.Module) -> str:
    digest = hashlib.sha256()
    for name, tensor in sorted(net.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def levels_for(train_levels: int, train_width: int, width: int) -> int:
    return max(1, train_levels + round(math.log2(width / train_width)))


def inference_levels(net: torch.nn.Module, datamodule: MVSDataModule, width: int, n_levels: int | None = None) -> int:
    """``n_levels`` if given, else the network's training levels plus log2(``width`` / training width)."""
    if n_levels:
        return int(n_levels)
    train = datamodule.training_size()
    return levels_for(net.n_levels, train[0], width) if train else net.n_levels


class PseudoLabeler:
    """Algorithm 1, lines 2-6. ``consistency=None`` turns filtering off, ``surface=None`` turns MLF off."""

    def __init__(
        self,
        inference: Inference,
        consistency: ConsistencyFilter | None,
        fusion: Fusion,
        surface: PoissonSurface | None,
        label_thresholds: Sequence[float] = (2.0, 4.0, 8.0),
    ) -> None:
        self.inference, self.consistency, self.fusion, self.surface = inference, consistency, fusion, surface
        self.label_thresholds = tuple(label_thresholds)

    def run(
        self,
        net: torch.nn.Module,
        datamodule: MVSDataModule,
        round_dir: str | Path,
        previous_labels: Path | None = None,
        progress: bool = True,
    ) -> RoundResult:
        """The round's stages in order, each skipped when its manifest says it is complete."""
        round_ = self._round(net, datamodule, Path(round_dir), previous_labels, progress)
        stages: list[_Stage] = [_Infer(self, round_), _Filter(self, round_)]
        if self.surface is not None:
            stages += [_Fuse(self, round_), _Surface(self, round_)]
        stages.append(_Render(self, round_))
        done: dict[str, StageDir] = {}
        summaries: dict[str, dict] = {}
        for stage in stages:
            folder = StageDir(round_.dir, stage.folder, stage.params(), stage.upstream(done))
            done[stage.folder] = folder
            summaries[stage.name] = _run_stage(
                folder, stage.items(), partial(stage.work, done), partial(stage.summarize, done)
            )
        return RoundResult(done["labels"].path, self._metrics(summaries))

    def _round(
        self, net: torch.nn.Module, datamodule: MVSDataModule, round_dir: Path, previous: Path | None, progress: bool
    ) -> _Round:
        scenes = datamodule.scenes("train")
        light = self._light(datamodule, scenes)
        dataset = datamodule.dataset(
            "train",
            n_src_views=self.inference.n_src_views,
            lights=(light,),
            image_set=self.inference.image_set,
            image_size=self.inference.image_size,
            depth_source="none",
        )
        height, width = dataset[0]["images"].shape[-2:]
        n_levels = inference_levels(net, datamodule, width, self.inference.n_levels)
        dist.broadcast_module(net)  # every rank infers with rank 0's network (and fingerprints it alike)
        if dist.rank() == 0:
            log.info(
                "pseudo labels: %d views at %dx%d, %d levels -> %s", len(dataset), width, height, n_levels, round_dir
            )
        return _Round(
            dir=round_dir,
            net=net,
            scenes=scenes,
            dataset=dataset,
            cameras={s.name: self._training_cameras(datamodule, s) for s in scenes},
            training_size=datamodule.training_size(),
            light=light,
            n_levels=n_levels,
            previous_labels=previous,
            progress=progress and dist.rank() == 0,
        )

    def _metrics(self, summaries: dict[str, dict]) -> dict[str, float]:
        metrics = {f"time/{stage}_s": summary["seconds"] for stage, summary in summaries.items()}
        metrics["kept_fraction"] = summaries["filter"]["kept_fraction"]
        if "fuse" in summaries:
            metrics["points"] = summaries["fuse"]["points"]
        quality = ("coverage", "abs_err", "median_bias", *(threshold_name(t) for t in self.label_thresholds))
        quality += tuple(f"model_{name}" for name in quality[1:])
        metrics.update({k: summaries["render"][k] for k in quality if k in summaries["render"]})
        return metrics

    def label_quality(
        self, scenes: list[Scene], cameras: dict, labels_dir: Path, infer_dir: Path | None = None
    ) -> dict[str, float]:
        """Coverage (labelled share of pixels) and, against ground truth where it exists, the label error
        and -- on the same labelled pixels -- the error of the depths the labels were made from
        (``infer_dir``'s, block means at the label size): mean absolute error, median signed error
        (``median_bias``, below 0 nearer the camera) and shares within the thresholds. Self-training can only
        help where the labels beat the model. Ground truth is never used for training."""
        labelled = pixels = 0
        signed: dict[str, list[np.ndarray]] = {"label": [], "model": []}
        for scene in scenes:
            for v in sorted(scene.pairs):
                label = read_pfm(pseudo_label_path(labels_dir, scene.name, v))
                labelled, pixels = labelled + int((label > 0).sum()), pixels + label.size
                gt_path = scene.views[v].depth
                if gt_path is None:
                    continue
                size = (label.shape[1], label.shape[0])
                gt = resize_depth(read_pfm(gt_path), size)
                both = (label > 0) & (gt > 0)
                estimates = {"label": label}
                if infer_dir is not None:
                    # block means of the HRR depths: none where a block straddles an edge, compared nowhere
                    estimates["model"] = resize_depth(read_pfm(inferred_paths(infer_dir, scene.name, v)[0]), size)
                    both &= estimates["model"] > 0
                for name, estimate in estimates.items():
                    signed[name].append((estimate[both] - gt[both]).astype(np.float64))
        out = {"coverage": labelled / max(pixels, 1)}
        for name, prefix in (("label", ""), ("model", "model_")):
            errors = np.concatenate(signed[name]) if signed[name] else np.zeros(0)
            if not errors.size:
                continue
            out[f"{prefix}abs_err"] = float(np.abs(errors).mean())
            out[f"{prefix}median_bias"] = float(np.median(errors))
            within = {threshold_name(t): float((np.abs(errors) <= t).mean()) for t in self.label_thresholds}
            out.update({f"{prefix}{name}": share for name, share in within.items()})
        return out

    def _light(self, datamodule: MVSDataModule, scenes: list[Scene]) -> int:
        if self.inference.light is not None:
            return self.inference.light
        lights = scenes[0].lights
        wanted = [l for l in datamodule.lights["test"] if l in lights]
        return wanted[0] if wanted else lights[0]

    @staticmethod
    def _training_cameras(datamodule: MVSDataModule, scene: Scene) -> dict[int, Camera]:
        cameras = {v: view.camera for v, view in scene.views.items()}
        if datamodule.image_size is not None:
            cameras = {v: resize_camera(c, datamodule.image_size) for v, c in cameras.items()}
        return cameras


@dataclass
class _Round:
    """What every stage of one round reads."""

    dir: Path
    net: torch.nn.Module
    scenes: list[Scene]
    dataset: MVSDataset  # the training views at the inference size, one light
    cameras: dict[str, dict[int, Camera]]  # the training cameras (the labels' size) per scene
    training_size: tuple[int, int] | None
    light: int
    n_levels: int
    previous_labels: Path | None
    progress: bool

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.scenes]


class _Stage:
    """One stage of a round: its folder and parameters, the fingerprints of what it reads, the items the
    ranks share, the work on one rank's share and the summary of every rank's results."""

    name: str  # the key of its time in the round's metrics
    folder: str

    def __init__(self, labeler: PseudoLabeler, round_: _Round) -> None:
        self.labeler, self.round = labeler, round_

    def params(self) -> dict:
        raise NotImplementedError

    def upstream(self, done: dict[str, StageDir]) -> dict:
        raise NotImplementedError

    def items(self) -> list:
        return self.round.scenes

    def work(self, done: dict[str, StageDir], mine: list) -> dict:
        raise NotImplementedError

    def summarize(self, done: dict[str, StageDir], parts: list[dict]) -> dict:
        return {}


class _Infer(_Stage):
    """The network's depth, confidence and camera for every training view (HRR or LRI)."""

    name = folder = "infer"

    def params(self) -> dict:
        params = {k: v for k, v in asdict(self.labeler.inference).items() if k != "num_workers"}
        return {**params, "light": self.round.light, "n_levels": self.round.n_levels}

    def upstream(self, done: dict[str, StageDir]) -> dict:
        return {"weights": weights_fingerprint(self.round.net), "scenes": self.round.names}

    def items(self) -> list:
        return list(range(len(self.round.dataset)))

    def work(self, done: dict[str, StageDir], mine: list) -> dict:
        r = self.round
        inference, out = self.labeler.inference, done["infer"].path
        workers = inference.num_workers
        return infer_depths(r.net, r.dataset, out, r.n_levels, inference.autocast, r.progress, mine, workers)

    def summarize(self, done: dict[str, StageDir], parts: list[dict]) -> dict:
        return _add_counts(parts)


class _Filter(_Stage):
    """Multi-view consistency: each depth kept (and averaged) where enough neighbours agree."""

    name = folder = "filter"

    def params(self) -> dict:
        return asdict(self.labeler.consistency) if self.labeler.consistency else {"off": True}

    def upstream(self, done: dict[str, StageDir]) -> dict:
        return {"infer": done["infer"].fingerprint}

    def items(self) -> list:
        """``(scene index, view)``; ``(scene index, None)`` for a whole scene, when a view depends on those
        before it (``unique``)."""
        scenes = self.round.scenes
        if self.labeler.consistency is not None and self.labeler.consistency.unique:
            return [(i, None) for i in range(len(scenes))]
        return [(i, v) for i, scene in enumerate(scenes) for v in sorted(scene.pairs)]

    def work(self, done: dict[str, StageDir], mine: list) -> dict:
        by_scene: dict[int, list[int] | None] = {}
        for i, v in mine:
            by_scene[i] = None if v is None else [*by_scene.get(i, []), v]
        device = next(self.round.net.parameters()).device
        counts = [
            filter_depths(
                self.round.scenes[i], done["infer"].path, done["filter"].path, self.labeler.consistency, device, views
            )
            for i, views in _bar(list(by_scene.items()), "filter", self.round.progress)
        ]
        return {"kept": sum(c["kept"] for c in counts), "pixels": sum(c["pixels"] for c in counts)}

    def summarize(self, done: dict[str, StageDir], parts: list[dict]) -> dict:
        counts = _add_counts(parts)
        return {"kept_fraction": counts["kept"] / max(counts["pixels"], 1)}


class _Fuse(_Stage):
    """One coloured world cloud per scene from its filtered depths (MLF's input)."""

    name = folder = "fuse"

    def params(self) -> dict:
        return asdict(self.labeler.fusion)

    def upstream(self, done: dict[str, StageDir]) -> dict:
        return {"filter": done["filter"].fingerprint}

    def work(self, done: dict[str, StageDir], mine: list) -> dict:
        r = self.round
        for scene in _bar(mine, "fuse", r.progress):
            out = done["fuse"].path / f"{scene.name}.ply"
            if not out.is_file():
                image_set = self.labeler.inference.image_set
                fuse_scene(scene, done["infer"].path, done["filter"].path, out, self.labeler.fusion, image_set, r.light)
        return {}

    def summarize(self, done: dict[str, StageDir], parts: list[dict]) -> dict:
        return {"points": sum(ply_vertex_count(done["fuse"].path / f"{n}.ply") for n in self.round.names)}


class _Surface(_Stage):
    """Screened Poisson per scene; a scene whose cloud is too small is skipped (it keeps its labels)."""

    name = folder = "surface"

    def params(self) -> dict:
        return asdict(self.labeler.surface)

    def upstream(self, done: dict[str, StageDir]) -> dict:
        return {"fuse": done["fuse"].fingerprint}

    def work(self, done: dict[str, StageDir], mine: list) -> dict:
        skipped = {}
        for scene in _bar(mine, "surface", self.round.progress):
            out = done["surface"].path / f"{scene.name}.ply"
            if not out.is_file():
                result = surface_scene(done["fuse"].path / f"{scene.name}.ply", out, self.labeler.surface)
                if "skipped" in result:
                    skipped[scene.name] = result["skipped"]
        return skipped

    def summarize(self, done: dict[str, StageDir], parts: list[dict]) -> dict:
        skipped = _merge(parts)
        return {"skipped": {n: skipped[n] for n in self.round.names if n in skipped}}


class _Render(_Stage):
    """The labels at the training size: the surface ray-cast into every view (without MLF, the filtered
    depths resampled), and their quality against ground truth where it exists."""

    name, folder = "render", "labels"

    def params(self) -> dict:
        return {"mlf": self.labeler.surface is not None, "training_size": self.round.training_size}

    def upstream(self, done: dict[str, StageDir]) -> dict:
        last = {"surface": done["surface"].fingerprint} if "surface" in done else {"filter": done["filter"].fingerprint}
        return {**last, "previous": str(self.round.previous_labels)}

    def work(self, done: dict[str, StageDir], mine: list) -> dict:
        r = self.round
        mesh_dir = done["surface"].path if "surface" in done else None
        return {
            scene.name: label_scene(
                scene,
                r.cameras[scene.name],
                done["labels"].path,
                mesh_dir / f"{scene.name}.ply" if mesh_dir is not None else None,
                done["filter"].path,
                r.previous_labels,
            )["source"]
            for scene in _bar(mine, "render", r.progress)
        }

    def summarize(self, done: dict[str, StageDir], parts: list[dict]) -> dict:
        sources = _merge(parts)
        # over every scene once all are rendered, in one order: the same sums however the work was shared
        r = self.round
        quality = self.labeler.label_quality(r.scenes, r.cameras, done["labels"].path, done["infer"].path)
        return {"sources": {n: sources[n] for n in r.names}, **quality}


def _run_stage(stage: StageDir, items: list, work: Callable[[list], dict], summarize: Callable[[list], dict]) -> dict:
    """Unless ``stage`` is complete, ``work`` on this rank's share of ``items`` (all of them in one
    process), then ``summarize`` of every rank's ``work`` result; the stage's summary (with
    ``seconds``) either way, the same on every rank.

    Only rank 0 reads and writes the manifest: it opens the stage (removing stale outputs) while
    the others wait, and finishes it once every rank's share is written.
    """
    if not dist.on_rank_zero(stage.begin):
        start = time.perf_counter()
        parts = dist.gather(lambda: work(dist.shard(items)))
        dist.on_rank_zero(lambda: stage.finish({**summarize(parts), "seconds": time.perf_counter() - start}))
    return dist.on_rank_zero(lambda: stage.summary)


def _add_counts(parts: list[dict]) -> dict:
    return {key: sum(part[key] for part in parts) for key in parts[0]}


def _merge(parts: list[dict]) -> dict:
    return {key: value for part in parts for key, value in part.items()}


def _bar(items: list, what: str, progress: bool):
    return tqdm(items, desc=f"{what} ({len(items)} scenes)", disable=not progress, leave=False)


def ply_vertex_count(path: Path) -> int:
    with open(path, "rb") as f:
        for line in f:
            if line.startswith(b"element vertex"):
                return int(line.split()[2])
            if line.startswith(b"end_header"):
                break
    return 0
