"""Where the time of the pipeline's two hot loops goes: one initialisation step and one HRR view.

Runs CVP-MVSNet as the default pipeline does (fp32, batch 1, random weights: timing does not
depend on them) on random images with a real rig's geometry, and prints, for each workload, the
wall time of its phases (forward, loss, backward, optimiser) and a torch.profiler breakdown of
its CPU time by operator family (3D convolutions, 2D convolutions, sampling, the rest).

    python bench/profile_step.py                        # the demo's sizes: train 128x96, HRR 256x192
    python bench/profile_step.py --size 160x128         # the paper's training size (HRR at twice it)
    python bench/profile_step.py --threads 1 --repeats 5
    python bench/profile_step.py --scan 12              # also: a scan's inference, with and without the feature cache
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict

import torch
from torch.profiler import ProfilerActivity, profile

from mvsself.losses import SynthesisLoss
from mvsself.models import CVPMVSNet
from mvsself.models.batch import FeatureCache, inference_mode, predict_sample


def family(name: str, input_shapes: list) -> str:
    """An operator's family; convolutions split by the rank of their input (5: 3D, 4: 2D)."""
    if "conv" in name:
        rank = len(input_shapes[0]) if input_shapes and input_shapes[0] else 0
        return "conv3d" if rank == 5 else "conv2d"
    for label, key in (("grid_sample", "grid_sampler"), ("batch_norm", "batch_norm"), ("softmax", "softmax")):
        if key in name:
            return label
    return "other"


def rig(batch: int, views: int, width: int, height: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Cameras 40 units apart on a line, looking at a scene 425-905 units away (DTU-like)."""
    f = 1.1 * width
    K = torch.tensor([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]]).expand(batch, views, 3, 3).clone()
    E = torch.eye(4).expand(batch, views, 4, 4).clone()
    for v in range(views):
        E[:, v, 0, 3] = -40.0 * v
    return K, E


def breakdown(prof) -> dict[str, float]:
    """Self CPU seconds per operator family (leaf operators only, so nothing counts twice)."""
    seconds: dict[str, float] = defaultdict(float)
    for event in prof.key_averages(group_by_input_shape=True):
        if event.key.startswith("aten::"):
            seconds[family(event.key, event.input_shapes)] += event.self_cpu_time_total / 1e6
    return dict(seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", default="128x96", help="training WxH (HRR runs at twice it, one level more)")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--scan", type=int, default=0, help="also infer a scan of this many views at the HRR size (2 and 4 sources)"
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    width, height = (int(x) for x in args.size.split("x"))
    torch.manual_seed(0)
    net = CVPMVSNet()
    loss = SynthesisLoss({"gradient": 1.0, "ssim": 1.0, "perceptual": 0.0, "smoothness": 0.1})
    optimizer = torch.optim.Adam(net.parameters(), 1e-3)
    depth_min, depth_max = torch.tensor([425.0]), torch.tensor([905.0])

    images = torch.rand(1, 3, 3, height, width)
    K, E = rig(1, 3, width, height)

    def train_step() -> dict[str, float]:
        t0 = time.perf_counter()
        out = net(images, K, E, depth_min, depth_max)
        t1 = time.perf_counter()
        total = loss(out, E)["total"]
        t2 = time.perf_counter()
        optimizer.zero_grad()
        total.backward()
        t3 = time.perf_counter()
        optimizer.step()
        t4 = time.perf_counter()
        return {"forward": t1 - t0, "loss": t2 - t1, "backward": t3 - t2, "optimiser": t4 - t3}

    hr_images = torch.rand(1, 3, 3, 2 * height, 2 * width)
    hr_K, hr_E = rig(1, 3, 2 * width, 2 * height)

    def hrr_view() -> dict[str, float]:
        net.eval()
        t0 = time.perf_counter()
        with torch.no_grad():
            net(hr_images, hr_K, hr_E, depth_min, depth_max, n_levels=3)
        net.train()
        return {"forward": time.perf_counter() - t0}

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, fp32")
    for name, work in (
        (f"init step {width}x{height}, 2 levels", train_step),
        (f"HRR view {2 * width}x{2 * height}, 3 levels", hrr_view),
    ):
        work()  # warm-up
        runs = [work() for _ in range(args.repeats)]
        phases = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            work()
        families = breakdown(prof)
        total = sum(families.values())
        print(f"\n### {name}: {sum(phases.values()):.3f} s (median of {args.repeats})\n")
        print("| phase | s |\n|---|---|")
        for k, v in phases.items():
            print(f"| {k} | {v:.3f} |")
        print("\n| operators | CPU s | share |\n|---|---|---|")
        for k, v in sorted(families.items(), key=lambda kv: -kv[1]):
            print(f"| {k} | {v:.3f} | {v / total:.0%} |")
    if args.scan:
        scan_inference(net, args.scan, 2 * width, 2 * height, depth_min, depth_max)


def scan_inference(net: CVPMVSNet, n_views: int, width: int, height: int, depth_min, depth_max) -> None:
    """A scan's inference as evaluation and the pseudo labels run it: every view the reference of one
    sample, its nearest views on a line the sources; each view's features computed per sample, or
    once (``FeatureCache``, the default of ``predict_views``)."""
    images = torch.rand(n_views, 3, height, width)
    K, E = rig(1, n_views, width, height)
    print(f"\n### a scan of {n_views} views, {width}x{height}, 3 levels: s per view\n")
    print("| sources | per sample | feature cache | speed-up |\n|---|---|---|---|")
    for n_src in (2, 4):
        samples = []
        for ref in range(n_views):
            views = [ref, *sorted(range(n_views), key=lambda v: (abs(v - ref), v))[1 : n_src + 1]]
            samples.append(
                {
                    "images": images[views],
                    "intrinsics": K[0, views],
                    "extrinsics": E[0, views],
                    "depth_min": depth_min[0],
                    "depth_max": depth_max[0],
                    "scene": "scan",
                    "view_ids": torch.tensor(views),
                }
            )
        seconds = {}
        for name, make_cache in (("per sample", lambda: None), ("cache", FeatureCache)):
            cache = make_cache()
            with inference_mode(net, "off"):
                t0 = time.perf_counter()
                for sample in samples:
                    predict_sample(net, sample, 3, cache)
            seconds[name] = (time.perf_counter() - t0) / n_views
        per, cached = seconds["per sample"], seconds["cache"]
        print(f"| {n_src} | {per:.3f} | {cached:.3f} | {per / cached:.2f}x |")


if __name__ == "__main__":
    main()
