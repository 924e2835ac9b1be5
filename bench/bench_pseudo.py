"""Time and peak memory of each pseudo-label stage, per scan (not a test).

A pseudo-label round (``mvsself.pseudo``) is infer (HRR) -> filter -> fuse -> surface (Screened
Poisson) -> labels (ray cast into every training view). This script runs the project's own
stages (``mvsself.pseudo.stages``, their ``run`` without the round's runner) one scan at a time,
with the parameters of the composed config (``conf/config.yaml`` with ``data=<--data>`` and
``pseudo``'s labeler, overridable as Hydra ``key=value`` arguments), and prints one markdown row
per (scan, stage).

Which depths the later stages see (``--depths``):

* ``oracle`` (default where the data has ground-truth depth, e.g. the synthetic data): the network
  runs as usual, so the infer row is the real inference cost, but each written depth map is the
  view's ground truth (nearest-resampled to the inference size) with confidence 1. The filter,
  fusion, Poisson and rendering rows then work on realistic geometry without a trained network.
* ``gt``: as ``oracle``, but the network is not run (the infer row is then the cost of loading the
  images and writing the maps): for sizes whose inference does not fit the time on a CPU, e.g. a
  49-view 1280x1024 scan (docs/results.md, "DTU size on CPU").
* ``net``: the network's own depths (``--ckpt`` for trained weights; without it a randomly
  initialised network, seed ``--seed``, whose depths make the later stages unrepresentative).

Measuring: each stage call is timed with ``time.perf_counter`` (``seconds``) and
``time.process_time`` (``cpu s``, every thread of the process: on a shared machine other jobs
inflate the wall time more than it). Peak memory is the process's
resident-set high-water mark during the stage: before it, garbage is collected, glibc is asked
to return freed heap (``malloc_trim``) and the kernel's mark is reset (``/proc/self/clear_refs``
``5``); after it ``VmHWM`` is read from ``/proc/self/status``. ``peak MiB`` is that mark (it
includes the interpreter, torch, Open3D, the network and the data: about 0.5 GiB before any stage),
``+MiB`` the part above the RSS at the stage's start. Where ``clear_refs`` is not writable, a
2 ms sampling thread (``bench_backbone.PeakRSS``) is used instead. On CUDA ``cuda MiB`` is
``torch.cuda.max_memory_allocated`` during the stage.

Outputs go where a round writes them (``<out>/round1/{infer,filter,fuse,surface,labels}`` with
stage manifests, as ``PseudoLabeler.run``); ``--out`` keeps them, else a temporary folder is used.
The stages skip items whose outputs exist, so ``<out>/round1`` must not exist yet.

``--quick``: the first training scan only, inference on the training-size images (LRI; the
synthetic data: 160x128, 2 levels) and Poisson depth at most 7, unless given explicitly.

    python bench/bench_pseudo.py [--quick] [--data synthetic|dtu_scan24] [--scans scan1,scan2]
        [--ckpt PATH] [--depths oracle|gt|net] [--size 320x256] [--levels 3] [--sources 2]
        [--image-set hr|train] [--autocast auto|off|bfloat16] [--poisson-depth 8] [--device cpu]
        [--until filter|fuse|surface|labels] [--out DIR] [key=value ...]
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import gc
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra import compose, initialize_config_dir
from omegaconf import open_dict

import mvsself.conf  # noqa: F401  (registers the config schemas conf/ names: composing it by its folder needs them)
from mvsself.data.transforms import resize_depth
from mvsself.io import ply_vertex_count, read_pfm
from mvsself.models.cvp_mvsnet import CVPMVSNetOutput
from mvsself.pseudo import PseudoLabeler, RoundLayout, Stage, StageDir, inference_levels
from mvsself.pseudo.runner import unwritten
from mvsself.pseudo.stages import (
    FilterStage,
    FuseStage,
    InferStage,
    LabelStage,
    SurfaceStage,
    weights_fingerprint,
)
from mvsself.tasks.building import build_datamodule, build_net
from mvsself.types import Scene

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "src" / "mvsself" / "conf"
MiB = 2**20
LABELER = "pseudo.callback.labeler"


# --------------------------------------------------------------------------- measuring
def _status_kib(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise KeyError(field)


def _can_reset_hwm() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _sampler():
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_backbone import PeakRSS

    return PeakRSS()


class StageMeter:
    """Wall time, RSS high-water mark (absolute and above the start) and CUDA peak of one call."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.reset_hwm = _can_reset_hwm()
        try:
            self.libc = ctypes.CDLL("libc.so.6")
        except OSError:
            self.libc = None

    def __call__(self, fn: Callable[[], dict]) -> tuple[dict, dict]:
        gc.collect()
        if self.libc is not None:
            self.libc.malloc_trim(0)  # freed heap of earlier stages would otherwise hide this stage's growth
        cuda = self.device.type == "cuda"
        if cuda:
            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
            cuda_base = torch.cuda.memory_allocated(self.device)
        base = _status_kib("VmRSS") * 1024
        if self.reset_hwm:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
        sampler = contextlib.nullcontext() if self.reset_hwm else _sampler()
        with sampler:
            start, cpu = time.perf_counter(), time.process_time()
            result = fn()
            if cuda:
                torch.cuda.synchronize(self.device)
            seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
        peak = _status_kib("VmHWM") * 1024 if self.reset_hwm else sampler.peak
        stats = {"seconds": seconds, "cpu": cpu, "peak": peak, "delta": max(peak - base, 0)}
        if cuda:
            stats["cuda"] = torch.cuda.max_memory_allocated(self.device) - cuda_base
        return result, stats


# --------------------------------------------------------------------------- the oracle
class OracleDepth(torch.nn.Module):
    """Runs ``net`` (for its time and memory; not with ``run_net=False``), then returns the reference
    view's ground-truth depth.

    The view is found by its camera (``extrinsics[0, 0]``) among the views of ``self.scene``.
    """

    def __init__(self, net: torch.nn.Module, run_net: bool = True) -> None:
        super().__init__()
        self.net, self.run_net = net, run_net
        self.scene: Scene | None = None

    @property
    def n_levels(self) -> int:
        return self.net.n_levels

    @property
    def conv_autocast(self) -> str | None:
        return self.net.conv_autocast

    @conv_autocast.setter
    def conv_autocast(self, value: str | None) -> None:
        self.net.conv_autocast = value

    def forward(self, images, intrinsics, extrinsics, depth_min, depth_max, n_levels=None):
        ref = extrinsics[0, 0].double().cpu().numpy()
        views = list(self.scene.views.values())
        view = min(views, key=lambda v: float(np.abs(v.camera.cam_T_world - ref).max()))
        height, width = images.shape[-2:]
        depth = torch.from_numpy(resize_depth(read_pfm(view.depth), (width, height)).copy())[None].to(images)
        if not self.run_net:
            return CVPMVSNetOutput([depth], torch.ones_like(depth))
        out = self.net(images, intrinsics, extrinsics, depth_min, depth_max, n_levels=n_levels)
        out.depths[0] = depth.to(out.depth)
        out.confidence = torch.ones_like(out.depth)
        return out


# --------------------------------------------------------------------------- the round
def parse_size(text: str) -> list[int]:
    width, height = text.lower().split("x")
    return [int(width), int(height)]


def compose_config(args: argparse.Namespace):
    overrides = [f"data={args.data}"]
    if args.size:
        width, height = parse_size(args.size)
        overrides.append(f"{LABELER}.inference.image_size=[{width},{height}]")
    for option, key in (
        ("levels", "inference.n_levels"),
        ("sources", "inference.n_src_views"),
        ("image_set", "inference.image_set"),
        ("autocast", "inference.autocast"),
        ("poisson_depth", "surface.depth"),
    ):
        if getattr(args, option) is not None:
            overrides.append(f"{LABELER}.{key}={getattr(args, option)}")
    os.environ.setdefault("MVSSELF_ROOT", str(ROOT))  # paths.root_dir, as run.py sets it
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=overrides + list(args.overrides))
    with open_dict(cfg):
        cfg.ckpt = str(args.ckpt) if args.ckpt else None
        labeler = cfg.pseudo.callback.labeler
        if args.quick and args.poisson_depth is None and labeler.surface is not None:
            labeler.surface.depth = min(7, labeler.surface.depth)
        if args.quick and args.image_set is None and args.size is None:
            labeler.inference.image_set = "train"
    return cfg


def fmt_count(n: int, unit: str) -> str:
    return f"{n:,} {unit}"


def run(args: argparse.Namespace, out_root: Path) -> list[dict]:
    cfg = compose_config(args)
    device = torch.device(args.device)
    datamodule = build_datamodule(cfg)
    datamodule.prepare_data()  # the synthetic data generates itself when missing
    labeler: PseudoLabeler = hydra.utils.instantiate(cfg.pseudo.callback.labeler, _convert_="all")
    inference = labeler.inference
    all_scenes = datamodule.scenes("train")
    scenes = all_scenes
    if args.scans:
        wanted = args.scans.split(",")
        scenes = [s for s in all_scenes if s.name in wanted]
        if len(scenes) != len(wanted):
            raise SystemExit(f"--scans {args.scans}: the training scans are {[s.name for s in all_scenes]}")
    elif args.quick:
        scenes = scenes[:1]
    image_set = inference.image_set
    if image_set == "hr" and not all(v.hr_images for s in scenes for v in s.views.values()):
        image_set = "train"  # e.g. DTU scan 24: no separate HR images, the files are at full size
        print("no high-resolution images in this data: inferring on its image files (image_set=train)")
    has_gt = all(v.depth is not None for s in scenes for v in s.views.values())
    depths = args.depths or ("oracle" if has_gt else "net")
    if depths in ("oracle", "gt") and not has_gt:
        raise SystemExit(f"--depths {depths} needs ground-truth depth maps; this data has none (use --depths net)")

    torch.manual_seed(args.seed)
    net = build_net(cfg, ckpt=cfg.ckpt).to(device)
    model = OracleDepth(net, run_net=depths == "oracle") if depths in ("oracle", "gt") else net
    light = labeler._light(datamodule, all_scenes)
    names = [s.name for s in scenes]

    def dataset(scene: Scene):
        return datamodule.dataset(
            "train",
            n_src_views=inference.n_src_views,
            lights=(light,),
            image_set=image_set,
            image_size=inference.image_size,
            depth_source="none",
            ref_views={scene.name: sorted(scene.pairs)},
        )

    height, width = dataset(scenes[0])[0]["images"].shape[-2:]
    n_levels = inference_levels(net, datamodule, width, inference.n_levels)
    print(
        f"data {args.data}: {len(scenes)} of {len(all_scenes)} training scans ({', '.join(names)}), light {light}; "
        f"depths {depths} ({'weights ' + str(args.ckpt) if args.ckpt else f'random weights, seed {args.seed}'}); "
        f"inference {image_set} {width}x{height}, {n_levels} levels, {inference.n_src_views} sources, "
        f"autocast {inference.autocast}; consistency {labeler.consistency}; fusion {labeler.fusion}; "
        f"Poisson depth {labeler.surface.depth if labeler.surface else None}; out {out_root}"
    )

    round_dir = out_root / "round1"
    if round_dir.exists():
        raise SystemExit(f"{round_dir} exists: its finished items would be skipped, not measured")
    layout = RoundLayout(round_dir)
    infer_params = {**asdict(inference), "image_set": image_set, "light": light, "n_levels": n_levels}
    infer_dir = StageDir(
        round_dir, layout.INFER, {**infer_params, "bench_depths": depths}, {"weights": weights_fingerprint(net)}
    )
    filter_dir = StageDir(round_dir, layout.FILTER, asdict(labeler.consistency), {"infer": infer_dir.fingerprint})
    meter = StageMeter(device)
    rows: list[dict] = []
    made: dict[str, Stage] = {}  # each stage's object of the last scene, the next stage's upstream

    def stage(stage_dir: StageDir, work: Callable[[Scene], tuple[str, str]]) -> None:
        stage_dir.begin()
        for scene in scenes:
            (items, result), stats = meter(lambda scene=scene: work(scene))
            rows.append({"scan": scene.name, "stage": stage_dir.name, "items": items, "result": result, **stats})
        stage_dir.finish({"bench": True})

    def make(one: Stage) -> list:
        """``one``'s items not written yet, made as a round makes them (without its manifests and ranks)."""
        made[one.folder] = one
        return list(one.run([item for item in one.items() if unwritten(one.outputs(item))]))

    def infer(scene: Scene) -> tuple[str, str]:
        model.scene = scene
        inferred = make(InferStage(layout, model, dataset(scene), inference, light, n_levels))
        return fmt_count(len(inferred), "views"), f"{width}x{height} L{n_levels} N{inference.n_src_views}"

    def filtering(scene: Scene) -> tuple[str, str]:
        one = FilterStage(layout, [scene], labeler.consistency, device, made[layout.INFER])
        make(one)
        return fmt_count(len(scene.pairs), "views"), f"kept {one.summarise([])['kept_fraction']:.1%}"

    stage(infer_dir, infer)
    stage(filter_dir, filtering)
    mlf = False
    if labeler.surface is not None and args.until in ("fuse", "surface", "labels"):
        fuse_dir = StageDir(round_dir, layout.FUSE, asdict(labeler.fusion), {"filter": filter_dir.fingerprint})
        surface_dir = StageDir(round_dir, layout.SURFACE, asdict(labeler.surface), {"fuse": fuse_dir.fingerprint})

        def fuse(scene: Scene) -> tuple[str, str]:
            make(FuseStage(layout, [scene], labeler.fusion, image_set, light, made[layout.FILTER]))
            return fmt_count(len(scene.pairs), "views"), fmt_count(ply_vertex_count(layout.cloud(scene.name)), "points")

        def surface(scene: Scene) -> tuple[str, str]:
            points = next(r for r in rows if r["stage"] == "fuse" and r["scan"] == scene.name)["result"]
            skipped = make(SurfaceStage(layout, [scene], labeler.surface, made[layout.FUSE]))
            if skipped and skipped[0]:
                return points, f"skipped: {skipped[0][scene.name]}"
            return points, fmt_count(ply_vertex_count(layout.mesh(scene.name)), "mesh vertices")

        stage(fuse_dir, fuse)
        if args.until == "fuse":
            return rows
        stage(surface_dir, surface)
        mlf = True
    if args.until != "labels":
        return rows

    upstream = {"surface": surface_dir.fingerprint} if mlf else {"filter": filter_dir.fingerprint}
    labels_dir = StageDir(round_dir, layout.LABELS, {"mlf": mlf}, upstream)
    cameras = {s.name: PseudoLabeler._training_cameras(datamodule, s) for s in scenes}
    labelled: dict[str, LabelStage] = {}

    def labels(scene: Scene) -> tuple[str, str]:
        last = made[layout.SURFACE] if mlf else made[layout.FILTER]
        one = LabelStage(layout, [scene], cameras, None, None, last, labeler.label_thresholds)
        make(one)
        labelled[scene.name] = one
        size = "x".join(map(str, cameras[scene.name][min(scene.pairs)].image_size))
        return fmt_count(len(scene.pairs), "views"), f"{size} from {one.source(scene).value}"

    stage(labels_dir, labels)
    for row in rows:  # label quality, outside the timed calls
        if row["stage"] == "labels":
            quality = labelled[row["scan"]].summarise([])
            row["result"] += f", coverage {quality['coverage']:.1%}"
            if "abs_err" in quality:
                row["result"] += f", abs err {quality['abs_err']:.2f}"
    return rows


def print_table(rows: list[dict], cuda: bool) -> None:
    order = {name: i for i, name in enumerate(("infer", "filter", "fuse", "surface", "labels"))}
    rows = sorted(rows, key=lambda r: (r["scan"], order[r["stage"]]))
    scans = sorted({r["scan"] for r in rows})
    if len(scans) > 1:
        for stage in sorted({r["stage"] for r in rows}, key=order.get):
            same = [r for r in rows if r["stage"] == stage]
            total = {
                "scan": "all",
                "stage": stage,
                "items": "",
                "result": "",
                "seconds": sum(r["seconds"] for r in same),
                "cpu": sum(r["cpu"] for r in same),
                "peak": max(r["peak"] for r in same),
                "delta": max(r["delta"] for r in same),
            }
            if cuda:
                total["cuda"] = max(r["cuda"] for r in same)
            rows.append(total)
    head = (
        ["scan", "stage", "items", "seconds", "cpu s", "peak MiB", "+MiB"] + (["cuda MiB"] if cuda else []) + ["result"]
    )
    print("\n| " + " | ".join(head) + " |")
    print("|" + "|".join("---" for _ in head) + "|")
    for r in rows:
        cells = [r["scan"], r["stage"], r["items"], f"{r['seconds']:.2f}", f"{r['cpu']:.2f}", f"{r['peak'] / MiB:.0f}"]
        cells.append(f"{r['delta'] / MiB:.0f}")
        cells += [f"{r['cuda'] / MiB:.0f}"] if cuda else []
        print("| " + " | ".join([*cells, r["result"]]) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default="synthetic", help="a conf/data config: synthetic (default), dtu_scan24, ...")
    parser.add_argument("--scans", default=None, help="comma-separated training scans (default: all; --quick: first)")
    parser.add_argument("--ckpt", type=Path, default=None, help="network weights (default: random init)")
    parser.add_argument(
        "--depths",
        choices=("oracle", "gt", "net"),
        default=None,
        help="oracle where GT depth exists, else net; gt: oracle without running the network",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the random initialisation")
    parser.add_argument("--size", default=None, help="inference image size WxH (default: the config's, HR images)")
    parser.add_argument("--levels", type=int, default=None, help="inference levels (default: training + log2 ratio)")
    parser.add_argument("--sources", type=int, default=None, help="source views at inference (default: config's)")
    parser.add_argument("--image-set", choices=("hr", "train"), default=None, help="HRR (hr) or LRI (train) images")
    parser.add_argument("--autocast", default=None, help="inference conv_autocast: auto, off, bfloat16 (config: auto)")
    parser.add_argument("--poisson-depth", type=int, default=None, help="Poisson octree depth (config: 8)")
    parser.add_argument("--device", default="cpu", help="torch device of inference and filtering")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch.set_num_threads (default: torch's; 1 on a loaded machine)"
    )
    parser.add_argument(
        "--quick", action="store_true", help="first training scan, training-size images (LRI), Poisson depth <= 7"
    )
    parser.add_argument(
        "--until",
        choices=("filter", "fuse", "surface", "labels"),
        default="labels",
        help="the last stage to run (default: every stage)",
    )
    parser.add_argument("--out", type=Path, default=None, help="keep the round here (default: a temporary folder)")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. pseudo.consistency.r_max=1 pseudo=gpu")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs, device {args.device}, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    tmp = None
    if args.out is None:
        tmp = Path(tempfile.mkdtemp(prefix="bench_pseudo_"))
    start = time.perf_counter()
    try:
        rows = run(args, args.out or tmp)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    print_table(rows, torch.device(args.device).type == "cuda")
    print(
        f"\n{time.perf_counter() - start:.1f} s in all (with data and network setup); "
        f"load average now {os.getloadavg()[0]:.2f}"
    )


if __name__ == "__main__":
    main()
