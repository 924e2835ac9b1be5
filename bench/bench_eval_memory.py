"""Peak host memory of evaluating the test scans (maps, fusion, measures, scores), against their number (not a test).

Runs ``mvsself.tasks.evaluate._score_my_scans``, the test-scan part of every evaluation (``task=eval``, the
pipeline's), on the data of the composed config, with *oracle predictions*: each test view's predicted depth is
its ground truth (confidence 1), the network is not run, so what is measured is the evaluation's own memory and
time at any image size. It prints, per run: the test scans and views, wall and process CPU seconds, the RSS
before the evaluation, the process's RSS high-water mark (``VmHWM``, interpreter and data included) and the most
test views' predictions (``ViewPrediction``) alive at once; then, per step of a scan's evaluation (predict,
maps, fusion, cloud pictures, measures without ground truth, DTU scores), its largest RSS high-water mark and
the part above the RSS at its start (the mark is reset before each call through ``/proc/self/clear_refs``, as
``bench_pseudo.py`` does; the run's peak is the largest of them).

``--maps-only`` replaces each scan's evaluation after its prediction by nothing: what is left is the
predicted maps the evaluation holds (all test scans' at once in the code before the streaming, one scan's
after), seconds instead of minutes at 1600x1200.

The same script measures an older checkout: put its ``src`` first on ``PYTHONPATH``
(``_score_my_scans``, ``predict_depths`` and ``ViewPrediction`` have the same names there).

    python bench/bench_eval_memory.py [--scans N] [--maps-only] [--threads 1] key=value ...
    # e.g. a 2-scan 1600x1200 test set made with
    # python run.py task=generate data.root=/tmp/eval_size data.generator.image_size=[800,600] ...
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import os
import tempfile
import time
import weakref
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from torch import nn

import mvsself.conf  # the package, and the config schemas registered for composing conf/ by its folder
from mvsself.eval import fusion
from mvsself.models.cvp_mvsnet import CVPMVSNetOutput
from mvsself.tasks import evaluate
from mvsself.tasks.building import build_datamodule

CONF = Path(mvsself.__file__).resolve().parent / "conf"
MiB = 2**20


def status_mib(field: str) -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    raise KeyError(field)


class Stub(nn.Module):
    """Where the evaluation asks the network for its device and training levels."""

    n_levels = 2

    def __init__(self) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(1))


def oracle_views(net, dataset, indices, n_levels=None, autocast=None, progress=True, desc="", **kwargs):
    """``predict_views`` with each sample's ground-truth depth as the prediction (no network)."""
    for i in indices:
        sample = dataset[i]
        depth = sample["depth"][None].clone()
        yield sample, CVPMVSNetOutput([depth], torch.ones_like(depth))


STEPS = ("predict_depths", "write_maps", "fuse_predictions", "write_cloud_pictures", "gt_free_measures")
STEPS += ("evaluate_dtu_cloud",)


def metered(fn, name: str, stats: dict):
    """``fn`` with its RSS high-water mark recorded into ``stats[name]`` (max over calls)."""
    libc = ctypes.CDLL("libc.so.6")

    def call(*args, **kwargs):
        gc.collect()
        libc.malloc_trim(0)
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        base = status_mib("VmRSS")
        result = fn(*args, **kwargs)
        peak = status_mib("VmHWM")
        old = stats.get(name, (0.0, 0.0))
        stats[name] = (max(old[0], peak), max(old[1], peak - base))
        return result

    return call


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scans", type=int, default=None, help="the first N test scans (default: all)")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument("--maps-only", action="store_true", help="predict the scans, evaluate nothing")
    parser.add_argument("--out", type=Path, default=None, help="keep the maps and clouds here (default: temporary)")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides: data.root=..., data.generator...")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", ["task=eval", *args.overrides])
    datamodule = build_datamodule(cfg)
    every = datamodule.scenes("test")
    chosen = every if args.scans is None else every[: args.scans]
    datamodule.scenes = lambda split: chosen if split == "test" else []
    views = sum(len(s.pairs) for s in chosen)
    alive, peak = [0], [0]

    def freed() -> None:
        alive[0] -= 1

    class Counted(fusion.ViewPrediction):
        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            alive[0] += 1
            peak[0] = max(peak[0], alive[0])
            weakref.finalize(self, freed)

    fusion.ViewPrediction, fusion.predict_views = Counted, oracle_views
    steps: dict[str, tuple[float, float]] = {}
    if args.maps_only:  # what stays is the maps: the peak is the interpreter, data and the maps held at once
        evaluate._evaluate_scan = lambda cfg, scene, *rest: evaluate.ScanResult(scene.name, {})
    else:
        for name in STEPS:
            setattr(evaluate, name, metered(getattr(evaluate, name), name, steps))
    print(f"mvsself from {Path(mvsself.__file__).parent}; torch {torch.get_num_threads()} threads")
    size = "x".join(map(str, next(iter(chosen[0].views.values())).camera.image_size))
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        before = status_mib("VmRSS")
        start, cpu = time.perf_counter(), time.process_time()
        results, _ = evaluate._score_my_scans(cfg, Stub(), datamodule, out, "eval", {})
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    top = max([status_mib("VmHWM"), *(v[0] for v in steps.values())])
    print("| test scans | views | size | seconds | cpu s | RSS before MiB | peak RSS MiB | views held at most |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| {len(chosen)} | {views} | {size} | {seconds:.1f} | {cpu:.1f} | {before:.0f} | {top:.0f} | {peak[0]} |")
    print("\n| step | peak RSS MiB | +MiB |\n|---|---|---|")
    for name, (high, added) in steps.items():
        print(f"| {name} | {high:.0f} | {added:.0f} |")
    for r in results:
        scores = r.scores or {}
        overall = scores.get("pcd/overall", float("nan"))
        print(f"{r.scene}: pcd/overall {overall:.3f}, fused points {scores.get('pcd/n_input')}")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
