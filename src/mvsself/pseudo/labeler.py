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
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mvsself import dist
from mvsself.data.datamodules import MVSDataModule
from mvsself.data.dataset import pseudo_label_path
from mvsself.data.transforms import resize_camera, resize_depth
from mvsself.eval.depth_metrics import threshold_name
from mvsself.io import read_pfm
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


@dataclass(frozen=True)
class Inference:
    """HRR: ``image_set="hr"`` (or a larger ``image_size``) with more levels; LRI: the training images.

    ``n_levels=None`` adds ``round(log2(inference width / training width))`` levels to the
    network's training levels (2 at 160x128 -> 5 at 1600x1200, as the paper). ``light=None``
    uses the first test light of the data.
    """

    image_set: str = "hr"
    image_size: Sequence[int] | None = None
    n_levels: int | None = None
    n_src_views: int = 4
    light: int | None = None
    # conv_autocast while inferring (null: the model's own; "auto": bf16 where the CPU has it natively)
    autocast: str | None = None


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
    """Algorithm 1, lines 2-6. ``filter=None`` turns filtering off, ``surface=None`` turns MLF off."""

    def __init__(
        self,
        inference: Inference,
        filter: ConsistencyFilter | None,
        fusion: Fusion,
        surface: PoissonSurface | None,
        label_thresholds: Sequence[float] = (2.0, 4.0, 8.0),
    ) -> None:
        self.inference, self.filter, self.fusion, self.surface = inference, filter, fusion, surface
        self.label_thresholds = tuple(label_thresholds)

    def run(
        self,
        net: torch.nn.Module,
        datamodule: MVSDataModule,
        round_dir: str | Path,
        previous_labels: Path | None = None,
        progress: bool = True,
    ) -> RoundResult:
        round_dir = Path(round_dir)
        progress = progress and dist.rank() == 0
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
        cameras = {s.name: self._training_cameras(datamodule, s) for s in scenes}
        height, width = dataset[0]["images"].shape[-2:]
        n_levels = inference_levels(net, datamodule, width, self.inference.n_levels)
        device = next(net.parameters()).device
        names = [s.name for s in scenes]
        dist.broadcast_module(net)  # every rank infers with rank 0's network (and fingerprints it alike)

        infer = StageDir(
            round_dir,
            "infer",
            {**asdict(self.inference), "light": light, "n_levels": n_levels},
            {"weights": weights_fingerprint(net), "scenes": names},
        )
        if dist.rank() == 0:
            log.info(
                "pseudo labels: %d views at %dx%d, %d levels -> %s", len(dataset), width, height, n_levels, round_dir
            )
        autocast = self.inference.autocast
        summaries = {
            "infer": _run_stage(
                infer,
                list(range(len(dataset))),
                lambda mine: infer_depths(net, dataset, infer.path, n_levels, autocast, progress, mine),
                _add_counts,
            )
        }

        filtering = StageDir(
            round_dir, "filter", asdict(self.filter) if self.filter else {"off": True}, {"infer": infer.fingerprint}
        )

        def run_filter(mine: list[tuple[int, int]]) -> dict:
            by_scene: dict[int, list[int] | None] = {}
            for i, v in mine:
                by_scene[i] = None if v is None else [*by_scene.get(i, []), v]
            counts = [
                filter_depths(scenes[i], infer.path, filtering.path, self.filter, device, views)
                for i, views in _bar(list(by_scene.items()), "filter", progress)
            ]
            return {"kept": sum(c["kept"] for c in counts), "pixels": sum(c["pixels"] for c in counts)}

        def kept_fraction(parts: list[dict]) -> dict:
            counts = _add_counts(parts)
            return {"kept_fraction": counts["kept"] / max(counts["pixels"], 1)}

        if self.filter is not None and self.filter.unique:  # a view depends on those before it: whole scenes
            view_items = [(i, None) for i in range(len(scenes))]
        else:
            view_items = [(i, v) for i, scene in enumerate(scenes) for v in sorted(scene.pairs)]
        summaries["filter"] = _run_stage(filtering, view_items, run_filter, kept_fraction)

        mesh_dir, upstream = None, {"filter": filtering.fingerprint}
        if self.surface is not None:
            fuse = StageDir(round_dir, "fuse", asdict(self.fusion), upstream)
            image_set = self.inference.image_set

            def run_fuse(mine: list[Scene]) -> dict:
                for scene in _bar(mine, "fuse", progress):
                    out = fuse.path / f"{scene.name}.ply"
                    if not out.is_file():
                        fuse_scene(scene, infer.path, filtering.path, out, self.fusion, image_set, light)
                return {}

            def count_points(parts: list[dict]) -> dict:
                return {"points": sum(ply_vertex_count(fuse.path / f"{n}.ply") for n in names)}

            summaries["fuse"] = _run_stage(fuse, scenes, run_fuse, count_points)
            surface = StageDir(round_dir, "surface", asdict(self.surface), {"fuse": fuse.fingerprint})

            def run_surface(mine: list[Scene]) -> dict:
                skipped = {}
                for scene in _bar(mine, "surface", progress):
                    out = surface.path / f"{scene.name}.ply"
                    if not out.is_file():
                        result = surface_scene(fuse.path / f"{scene.name}.ply", out, self.surface)
                        if "skipped" in result:
                            skipped[scene.name] = result["skipped"]
                return skipped

            def all_skipped(parts: list[dict]) -> dict:
                skipped = _merge(parts)
                return {"skipped": {n: skipped[n] for n in names if n in skipped}}

            summaries["surface"] = _run_stage(surface, scenes, run_surface, all_skipped)
            mesh_dir, upstream = surface.path, {"surface": surface.fingerprint}

        label_params = {"mlf": self.surface is not None, "training_size": datamodule.training_size()}
        labels = StageDir(round_dir, "labels", label_params, {**upstream, "previous": str(previous_labels)})

        def run_labels(mine: list[Scene]) -> dict:
            return {
                scene.name: label_scene(
                    scene,
                    cameras[scene.name],
                    labels.path,
                    mesh_dir / f"{scene.name}.ply" if mesh_dir is not None else None,
                    filtering.path,
                    previous_labels,
                )["source"]
                for scene in _bar(mine, "render", progress)
            }

        def sources_and_quality(parts: list[dict]) -> dict:
            sources = _merge(parts)
            # over every scene once all are rendered, in one order: the same sums however the work was shared
            quality = self.label_quality(scenes, cameras, labels.path, infer.path)
            return {"sources": {n: sources[n] for n in names}, **quality}

        summaries["render"] = _run_stage(labels, scenes, run_labels, sources_and_quality)

        metrics = {f"time/{stage}_s": summary["seconds"] for stage, summary in summaries.items()}
        metrics["kept_fraction"] = summaries["filter"]["kept_fraction"]
        if "fuse" in summaries:
            metrics["points"] = summaries["fuse"]["points"]
        quality = ("coverage", "abs_err", *(threshold_name(t) for t in self.label_thresholds))
        quality += tuple(f"model_{name}" for name in quality[1:])
        metrics.update({k: summaries["render"][k] for k in quality if k in summaries["render"]})
        return RoundResult(labels.path, metrics)

    def label_quality(
        self, scenes: list[Scene], cameras: dict, labels_dir: Path, infer_dir: Path | None = None
    ) -> dict[str, float]:
        """Coverage (labelled share of pixels) and, against ground truth where it exists, the label error
        and -- on the same labelled pixels -- the error of the depths the labels were made from
        (``infer_dir``'s, resampled to the label size): self-training can only help where the labels
        beat the model. Ground truth is never used for training."""
        labelled = pixels = compared = 0
        sums = {
            "label": [0.0, np.zeros(len(self.label_thresholds))],
            "model": [0.0, np.zeros(len(self.label_thresholds))],
        }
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
                    estimates["model"] = resize_depth(read_pfm(inferred_paths(infer_dir, scene.name, v)[0]), size)
                for name, estimate in estimates.items():
                    error = np.abs(estimate[both] - gt[both]).astype(np.float64)
                    sums[name][0] += error.sum()
                    sums[name][1] += [(error <= t).sum() for t in self.label_thresholds]
                compared += both.sum()
        out = {"coverage": labelled / max(pixels, 1)}
        if compared:
            for name, prefix in (("label", ""), ("model", "model_")):
                if name == "model" and infer_dir is None:
                    continue
                abs_sum, within = sums[name]
                out[f"{prefix}abs_err"] = abs_sum / compared
                out.update(
                    {
                        f"{prefix}{threshold_name(t)}": float(within[i] / compared)
                        for i, t in enumerate(self.label_thresholds)
                    }
                )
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
