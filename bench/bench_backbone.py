"""Time and peak memory of the CVP-MVSNet backbone (not a test).

Workloads (the ones the reference network was measured on, on this CPU: 3.2 s per training
step, 10.4 s per inference):

* ``train``: one training step, batch 1 (``--batch``: the reference trains at 16), 2 sources,
  160x128, 2 levels, smooth-L1 on every level against a fixed target + Adam.
* ``infer``: inference (no grad, eval mode) at 640x480, 4 levels, 4 sources on real DTU scan 24
  (MVSNet test layout: ``cams/{id:08d}_cam.txt``, ``images/{id:08d}.png``, ``pair.txt``).
* ``hr`` (``--hr``): inference at 1600x1200, 5 levels, 4 sources (the DTU images upsampled, K
  scaled accordingly), for peak memory at HRR resolution.
* ``sizes`` (``--only sizes``): inference over resolutions x levels, one row per ``WxH/L`` of
  ``--sizes`` (default ``160x128/2,320x256/3,640x512/4``; ``1600x1200/5`` is opt-in: add it to
  ``--sizes``, it takes about a minute per call on this CPU), ``--sources`` source views (4), the
  DTU images resized to each size (K scaled), for every variant asked for. Rows of a megapixel or
  more are timed once (``--repeats`` is for the small ones).

Variants, side by side in one run (each (workload, variant) in its own fresh process, so that
memory peaks and allocator state do not leak between them) on the same weights and inputs:

* ``default``: ``CVPMVSNet()`` as configured by ``conf/model/cvp_mvsnet.yaml`` (fp32, channels-last).
* ``compat``: ``reference_compat=True`` (reference numerics, same execution engine).
* ``plain``: ``fast_kernels=False``, i.e. NCHW modules as the reference executes them.
* ``bf16`` (``--bf16``): default + ``conv_autocast="bfloat16"`` (opt-in fast math).

Peak memory on CPU is the peak resident set size during the first call above the level before it,
sampled every 2 ms by a thread; on CUDA it is ``torch.cuda.max_memory_allocated``.

Allocation note (CPU): glibc returns every freed tensor above 32 MB to the kernel, so each new
large tensor is a fresh zero-filled mapping; at 640x480 that is ~20 % of the inference time spent in
the kernel. ``--retain-heap`` runs the children with
``GLIBC_TUNABLES=glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=<64 GiB>`` (freed memory stays in
the process and is reused) to show the effect; it is an environment setting, not part of the model.

    python bench/bench_backbone.py [--repeats 3] [--only train,infer,sizes] [--variants default,compat,plain]
        [--hr] [--bf16] [--sizes 160x128/2,320x256/3,640x512/4,1600x1200/5] [--sources 4]
        [--threads N] [--retain-heap] [--device cpu] [--batch 1] [--quick]

On a GPU (``--device cuda``) the times are taken after ``torch.cuda.synchronize`` and the peak is
``torch.cuda.max_memory_allocated`` above the level before the first call; ``bench/gpu_check.sh`` runs
``--device cuda --only train --batch 16 --variants default --bf16`` and ``--hr``.

``--quick``: the ``sizes`` rows 160x128/2 and 320x256/3 only, default, compat and bf16, one repeat.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from mvsself.geometry.cameras import scale_intrinsics
from mvsself.models import CVPMVSNet

DATA = Path("/work/shared/data/dtu_real/scan24")
RETAIN_HEAP = f"glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold={64 << 30}"


# --------------------------------------------------------------------------- data (minimal parsing)
def read_cam(path: Path) -> tuple[np.ndarray, np.ndarray, float, float]:
    """``K``, ``cam_T_world``, depth_min, depth_max of an MVSNet ``*_cam.txt``."""
    words = path.read_text().split()
    e = words.index("extrinsic")
    i = words.index("intrinsic")
    E = np.array(words[e + 1 : e + 17], dtype=np.float64).reshape(4, 4)
    K = np.array(words[i + 1 : i + 10], dtype=np.float64).reshape(3, 3)
    depth = [float(w) for w in words[i + 10 :]]
    d_max = depth[3] if len(depth) >= 4 else depth[0] + depth[1] * (depth[2] if len(depth) >= 3 else 192)
    return K, E, depth[0], d_max


def read_sources(path: Path, ref: int) -> list[int]:
    lines = path.read_text().split("\n")
    n = int(lines[0])
    for k in range(n):
        if int(lines[1 + 2 * k]) == ref:
            return [int(x) for x in lines[2 + 2 * k].split()[1::2]]
    raise KeyError(ref)


def load_views(root: Path, ref: int, n_src: int) -> dict[str, torch.Tensor]:
    ids = [ref, *read_sources(root / "pair.txt", ref)[:n_src]]
    images, Ks, Es = [], [], []
    for v in ids:
        img = cv2.imread(str(root / "images" / f"{v:08d}.png"), cv2.IMREAD_COLOR)[..., ::-1]
        images.append(torch.from_numpy(img.astype(np.float32) / 255.0).permute(2, 0, 1))
        K, E, d_min, d_max = read_cam(root / "cams" / f"{v:08d}_cam.txt")
        Ks.append(torch.from_numpy(K))
        Es.append(torch.from_numpy(E))
        if v == ref:
            rng = (d_min, d_max)
    return {
        "images": torch.stack(images)[None],
        "intrinsics": torch.stack(Ks)[None].float(),
        "extrinsics": torch.stack(Es)[None].float(),
        "depth_min": torch.tensor([rng[0]]),
        "depth_max": torch.tensor([rng[1]]),
    }


def resize(batch: dict[str, torch.Tensor], height: int, width: int) -> dict[str, torch.Tensor]:
    B, V, _, H, W = batch["images"].shape
    imgs = F.interpolate(batch["images"].flatten(0, 1), size=(height, width), mode="area" if height < H else "bilinear")
    out = dict(batch)
    out["images"] = imgs.view(B, V, 3, height, width).clamp(0, 1)
    out["intrinsics"] = scale_intrinsics(batch["intrinsics"], width / W, height / H)
    return out


# --------------------------------------------------------------------------- measuring
class PeakRSS:
    """Peak resident set size (bytes) above the level at ``__enter__``, sampled by a thread."""

    def __init__(self, interval: float = 0.002) -> None:
        self.interval = interval
        self.page = os.sysconf("SC_PAGE_SIZE")

    def _rss(self) -> int:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * self.page

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self._rss())
            time.sleep(self.interval)

    def __enter__(self) -> PeakRSS:
        self.base = self.peak = self._rss()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self._rss())

    @property
    def delta(self) -> int:
        return self.peak - self.base


def measure(fn, device: torch.device, repeats: int) -> tuple[list[float], list[float], float]:
    """Peak memory (bytes) of the first call, then wall and process-CPU times of ``repeats`` more calls.

    Run in a fresh process, the first call allocates everything anew, so its peak RSS above the
    level before it is the workload's peak (later calls reuse memory glibc kept). The CPU time (all
    threads) is reported too: other jobs on a shared machine inflate wall time more than it.
    """
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)
        fn()
        sync()
        peak = torch.cuda.max_memory_allocated(device) - base
    else:
        with PeakRSS() as p:
            fn()
        peak = p.delta
    times, cpu = [], []
    for _ in range(repeats):
        sync()
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return times, cpu, peak


# --------------------------------------------------------------------------- workloads
VARIANTS = {
    "default": {},
    "compat": {"reference_compat": True},
    "plain": {"fast_kernels": False},
    "bf16": {"conv_autocast": "bfloat16"},
}
WORKLOADS = {"train": "train 160x128 L2 N2", "infer": "infer 640x480 L4 N4", "hr": "infer 1600x1200 L5 N4"}
DEFAULT_SIZES = "160x128/2,320x256/3,640x512/4"
QUICK_SIZES = "160x128/2,320x256/3"
LARGE = 1_000_000  # pixels: rows this big are timed once


def parse_size(spec: str) -> tuple[int, int, int]:
    """``"640x512/4"`` -> (width, height, levels)."""
    try:
        size, levels = spec.split("/")
        width, height = size.lower().split("x")
        return int(width), int(height), int(levels)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a size is WIDTHxHEIGHT/LEVELS, e.g. 640x512/4; got {spec!r}") from None


def workload_name(work: str, n_src: int, batch: int = 1) -> str:
    if work == "train" and batch != 1:
        return f"{WORKLOADS[work]} B{batch}"
    if work in WORKLOADS:
        return WORKLOADS[work]
    width, height, levels = parse_size(work)
    return f"infer {width}x{height} L{levels} N{n_src}"


def train_step_fn(model: CVPMVSNet, batch: dict[str, torch.Tensor], target: list[torch.Tensor]):
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        out = model(**batch, n_levels=2)
        loss = sum(F.smooth_l1_loss(d, t) for d, t in zip(out.depths, target, strict=True))
        loss.backward()
        opt.step()

    return step


def infer_fn(model: CVPMVSNet, batch: dict[str, torch.Tensor], n_levels: int):
    def run() -> torch.Tensor:
        with torch.no_grad():
            return model(**batch, n_levels=n_levels).depth

    return run


def run_child(args: argparse.Namespace) -> None:
    """One (workload, variant) in this fresh process; results to ``args.child[2]``."""
    work, name, out_path = args.child
    device = torch.device(args.device)
    torch.manual_seed(0)
    weights = CVPMVSNet().state_dict()  # the same weights in every child
    model = CVPMVSNet(**VARIANTS[name])
    model.load_state_dict(weights)
    model = model.to(device).train(work == "train")
    views = load_views(args.data, ref=0, n_src=max(4, args.sources))
    depth = None
    if work == "train":
        small = {k: v[:, :3] if k in ("images", "intrinsics", "extrinsics") else v for k, v in views.items()}
        # the same sample args.batch times (the times and memory do not depend on the contents)
        small = {k: v.repeat(args.batch, *([1] * (v.dim() - 1))).to(device) for k, v in resize(small, 128, 160).items()}
        target = [torch.full((args.batch, 128 // 2**lv, 160 // 2**lv), 650.0, device=device) for lv in range(2)]
        times, cpu, peak = measure(train_step_fn(model, small, target), device, args.repeats)
    else:
        if work in WORKLOADS:
            (height, width, levels), n = (480, 640, 4) if work == "infer" else (1200, 1600, 5), 5
        else:
            (width, height, levels), n = parse_size(work), 1 + args.sources
        views = {k: v[:, :n] if k in ("images", "intrinsics", "extrinsics") else v for k, v in views.items()}
        batch = {k: v.to(device) for k, v in resize(views, height, width).items()}
        fn = infer_fn(model, batch, levels)
        times, cpu, peak = measure(fn, device, args.repeats if work != "hr" and width * height < LARGE else 1)
        depth = fn().cpu()
    torch.save({"times": times, "cpu": cpu, "peak": peak, "depth": depth}, out_path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3, help="timed calls after the first (measured) one")
    parser.add_argument("--device", default="cpu", help="torch device")
    parser.add_argument("--batch", type=int, default=1, help="batch size of the train workload")
    parser.add_argument("--data", type=Path, default=DATA, help="a scene in the MVSNet test layout (DTU scan 24)")
    parser.add_argument(
        "--only", default="train,infer", help=f"comma-separated workloads of {[*sorted(WORKLOADS), 'sizes']}"
    )
    parser.add_argument(
        "--sizes",
        default=None,
        help=f"rows of the sizes workload, comma-separated WxH/LEVELS (default {DEFAULT_SIZES}); adds the sizes "
        "workload (instead of train,infer if --only is not given)",
    )
    parser.add_argument("--sources", type=int, default=4, help="source views of the sizes rows")
    parser.add_argument(
        "--quick", action="store_true", help=f"sizes {QUICK_SIZES} only; default, compat, bf16; one repeat"
    )
    parser.add_argument("--variants", default="default,compat,plain", help=f"comma-separated, of {sorted(VARIANTS)}")
    parser.add_argument("--hr", action="store_true", help="add the 1600x1200 workload (default variant only)")
    parser.add_argument("--bf16", action="store_true", help="add the conv_autocast='bfloat16' variant")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    parser.add_argument("--retain-heap", action="store_true", help="run with glibc keeping freed memory")
    parser.add_argument("--child", nargs=3, metavar=("WORKLOAD", "VARIANT", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.quick:
        args.repeats, args.only, args.bf16 = 1, "sizes", True
        args.variants = "default,compat"
        args.sizes = args.sizes or QUICK_SIZES
    if args.sizes and "sizes" not in args.only.split(","):
        args.only = "sizes" if args.only == parser.get_default("only") else f"{args.only},sizes"
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.child:
        run_child(args)
        return

    env = dict(os.environ)
    if args.retain_heap:
        env["GLIBC_TUNABLES"] = RETAIN_HEAP
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}, "
        f"GLIBC_TUNABLES={env.get('GLIBC_TUNABLES', '')!r}, load average {os.getloadavg()[0]:.2f}"
    )
    names = args.variants.split(",") + (["bf16"] if args.bf16 and "bf16" not in args.variants else [])
    works = []
    for work in args.only.split(","):
        if work == "sizes":
            works += (args.sizes or DEFAULT_SIZES).split(",")
        elif work in WORKLOADS:
            works.append(work)
        else:
            parser.error(f"unknown workload {work!r}; expected some of {[*sorted(WORKLOADS), 'sizes']}")
    for work in works:
        try:
            workload_name(work, args.sources)  # fail here, not in a child
        except argparse.ArgumentTypeError as error:
            parser.error(str(error))
    jobs = [(w, n) for w in works for n in names]
    if args.hr:
        jobs.append(("hr", "default"))
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for work, name in jobs:
            out = Path(tmp) / f"{work.replace('/', 'L')}-{name}.pt"
            cmd = [sys.executable, __file__, "--child", work, name, str(out), "--repeats", str(args.repeats)]
            cmd += ["--device", args.device, "--data", str(args.data), "--sources", str(args.sources)]
            cmd += ["--batch", str(args.batch)]
            cmd += ["--threads", str(args.threads)] if args.threads else []
            subprocess.run(cmd, env=env, check=True)
            results[(work, name)] = torch.load(out, weights_only=True)

    print(
        f"\n{'workload':24s} {'variant':8s} {'wall med s':>10s} {'wall min s':>10s} {'cpu min s':>9s} {'peak MiB':>9s}"
    )
    for (work, name), r in results.items():
        label = workload_name(work, args.sources, args.batch)
        print(
            f"{label:24s} {name:8s} {statistics.median(r['times']):10.3f} {min(r['times']):10.3f} "
            f"{min(r['cpu']):9.2f} {r['peak'] / 2**20:9.0f}"
        )
    for (work, name), r in results.items():
        ref = results.get((work, "default"), {}).get("depth")
        if r["depth"] is not None and ref is not None and name != "default":
            diff = (r["depth"] - ref).abs()
            label = workload_name(work, args.sources)
            print(f"{label}: {name} vs default depth |diff| mean {diff.mean():.4f}, max {diff.max():.4f}")


if __name__ == "__main__":
    main()
