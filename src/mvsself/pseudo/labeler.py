"""One pseudo-label round over the training scenes: the stages of ``stages.py`` in order, resumable.

``PseudoLabeler.run(net, datamodule, round_dir)`` leaves ``round_dir/labels/{scene}/{view:08d}.pfm``
for every training view (the ``pseudo_dir`` the data reads next) and returns the round's
metrics: label coverage and, where ground truth exists, label error (never used for training).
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

from mvsself.data.datamodules import MVSDataModule
from mvsself.data.dataset import pseudo_label_path
from mvsself.data.transforms import resize_camera, resize_depth
from mvsself.eval.depth_metrics import threshold_name
from mvsself.io import read_pfm
from mvsself.pseudo.manifest import StageDir
from mvsself.pseudo.stages import Fusion, filter_depths, fuse_scene, infer_depths, label_scene, surface_scene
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

        infer = StageDir(
            round_dir,
            "infer",
            {**asdict(self.inference), "light": light, "n_levels": n_levels},
            {"weights": weights_fingerprint(net), "scenes": names},
        )
        log.info("pseudo labels: %d views at %dx%d, %d levels -> %s", len(dataset), width, height, n_levels, round_dir)
        autocast = self.inference.autocast
        summaries = {
            "infer": _run_stage(infer, lambda: infer_depths(net, dataset, infer.path, n_levels, autocast, progress))
        }

        filtering = StageDir(
            round_dir, "filter", asdict(self.filter) if self.filter else {"off": True}, {"infer": infer.fingerprint}
        )

        def run_filter() -> dict:
            counts = [
                filter_depths(scene, infer.path, filtering.path, self.filter, device)
                for scene in _bar(scenes, "filter", progress)
            ]
            return {"kept_fraction": sum(c["kept"] for c in counts) / max(sum(c["pixels"] for c in counts), 1)}

        summaries["filter"] = _run_stage(filtering, run_filter)

        mesh_dir, upstream = None, {"filter": filtering.fingerprint}
        if self.surface is not None:
            fuse = StageDir(round_dir, "fuse", asdict(self.fusion), upstream)
            image_set = self.inference.image_set

            def run_fuse() -> dict:
                for scene in _bar(scenes, "fuse", progress):
                    out = fuse.path / f"{scene.name}.ply"
                    if not out.is_file():
                        fuse_scene(scene, infer.path, filtering.path, out, self.fusion, image_set, light)
                return {"points": sum(ply_vertex_count(fuse.path / f"{n}.ply") for n in names)}

            summaries["fuse"] = _run_stage(fuse, run_fuse)
            surface = StageDir(round_dir, "surface", asdict(self.surface), {"fuse": fuse.fingerprint})

            def run_surface() -> dict:
                skipped = {}
                for scene in _bar(scenes, "surface", progress):
                    out = surface.path / f"{scene.name}.ply"
                    if not out.is_file():
                        result = surface_scene(fuse.path / f"{scene.name}.ply", out, self.surface)
                        if "skipped" in result:
                            skipped[scene.name] = result["skipped"]
                return {"skipped": skipped}

            summaries["surface"] = _run_stage(surface, run_surface)
            mesh_dir, upstream = surface.path, {"surface": surface.fingerprint}

        label_params = {"mlf": self.surface is not None, "training_size": datamodule.training_size()}
        labels = StageDir(round_dir, "labels", label_params, {**upstream, "previous": str(previous_labels)})

        def run_labels() -> dict:
            sources = {
                scene.name: label_scene(
                    scene,
                    cameras[scene.name],
                    labels.path,
                    mesh_dir / f"{scene.name}.ply" if mesh_dir is not None else None,
                    filtering.path,
                    previous_labels,
                )["source"]
                for scene in _bar(scenes, "render", progress)
            }
            return {"sources": sources, **self.label_quality(scenes, cameras, labels.path)}

        summaries["render"] = _run_stage(labels, run_labels)

        metrics = {f"time/{stage}_s": summary["seconds"] for stage, summary in summaries.items()}
        metrics["kept_fraction"] = summaries["filter"]["kept_fraction"]
        if "fuse" in summaries:
            metrics["points"] = summaries["fuse"]["points"]
        quality = ("coverage", "abs_err", *(threshold_name(t) for t in self.label_thresholds))
        metrics.update({k: summaries["render"][k] for k in quality if k in summaries["render"]})
        return RoundResult(labels.path, metrics)

    def label_quality(self, scenes: list[Scene], cameras: dict, labels_dir: Path) -> dict[str, float]:
        """Coverage (labelled share of pixels) and, against ground truth where it exists, the label error."""
        labelled = pixels = compared = 0
        abs_sum, within = 0.0, np.zeros(len(self.label_thresholds))
        for scene in scenes:
            for v in sorted(scene.pairs):
                label = read_pfm(pseudo_label_path(labels_dir, scene.name, v))
                labelled, pixels = labelled + int((label > 0).sum()), pixels + label.size
                gt_path = scene.views[v].depth
                if gt_path is None:
                    continue
                gt = resize_depth(read_pfm(gt_path), (label.shape[1], label.shape[0]))
                both = (label > 0) & (gt > 0)
                error = np.abs(label[both] - gt[both]).astype(np.float64)
                abs_sum += error.sum()
                within += [(error <= t).sum() for t in self.label_thresholds]
                compared += both.sum()
        out = {"coverage": labelled / max(pixels, 1)}
        if compared:
            out["abs_err"] = abs_sum / compared
            out.update({threshold_name(t): float(within[i] / compared) for i, t in enumerate(self.label_thresholds)})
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


def _run_stage(stage: StageDir, work: Callable[[], dict]) -> dict:
    """``work()`` unless the stage is complete; its summary (with ``seconds``) either way."""
    if not stage.begin():
        start = time.perf_counter()
        summary = work()
        stage.finish({**summary, "seconds": time.perf_counter() - start})
    return stage.summary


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
