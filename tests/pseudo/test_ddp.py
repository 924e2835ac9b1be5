"""Pseudo-label rounds over two processes (gloo on CPU) give what one process gives.

The two ranks are plain subprocesses with torchrun's environment (``MASTER_ADDR``, ``MASTER_PORT``,
``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``); each runs this file as a script (``_worker`` below) and
writes what it saw to a JSON file that the tests read.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from mvsself import dist
from mvsself.data.transforms import resize_depth
from mvsself.io import read_pfm
from mvsself.models.cvp_mvsnet import CVPMVSNetOutput

from support import CONF, ROOT, tiny_datamodule, tiny_generator

HERE = Path(__file__).resolve().parent
WORKER_TIMEOUT_S = 240


class SceneOracle(nn.Module):
    """The ground-truth depth of the reference view it finds by its image (the synthetic scenes share their poses)."""

    n_levels = 2

    def __init__(self, datamodule, nan_at: tuple[str, int] | None = None):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(1))
        dataset = datamodule.dataset("train", n_src_views=2, image_set="train", depth_source="none")
        self.views = []
        for i, key in enumerate(dataset.keys):
            scene = dataset.scenes[key.scene]
            depth = read_pfm(scene.views[key.ref_view].depth)
            if nan_at == (scene.name, key.ref_view):
                depth = np.full_like(depth, np.nan)
            self.views.append((dataset[i]["images"][0], depth))

    def forward(self, images, intrinsics, extrinsics, depth_min, depth_max, n_levels=None):
        H, W = images.shape[-2:]
        distances = [float((image - images[0, 0]).abs().mean()) for image, _ in self.views]
        depth = torch.from_numpy(resize_depth(self.views[int(np.argmin(distances))][1], (W, H)))[None]
        return CVPMVSNetOutput([depth], torch.ones_like(depth))


def _labeler():
    from test_round import _labeler as labeler

    from mvsself.recon import PoissonSurface

    # Open3D's Screened Poisson on several threads gives another mesh every run (3 runs, 3 meshes,
    # even in one process); on one thread it is deterministic, so the files can be compared bit for bit
    return labeler(surface=PoissonSurface(depth=7, density_quantile=0.02, min_points=100, n_threads=1))


@pytest.fixture(scope="module")
def three_scenes(tmp_path_factory):
    """Three training scenes: two ranks share them 2 + 1 (and the 24 views 12 + 12)."""
    from mvsself.data.synthetic import generate_dataset

    cfg = tiny_generator(train_scans=[1, 2, 4], val_scans=[], test_scans=[])
    root = tmp_path_factory.mktemp("three_scenes")
    generate_dataset(root, cfg, progress=False)
    return root, cfg


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(job: dict, out: Path, world: int = 2) -> list[dict]:
    """Run ``_worker(job)`` in ``world`` processes of one gloo group; what each rank reported, in rank order."""
    port = _free_port()
    procs = []
    for rank in range(world):
        env = {
            **os.environ,
            "MASTER_ADDR": "127.0.0.1",
            "MASTER_PORT": str(port),
            "RANK": str(rank),
            "LOCAL_RANK": str(rank),
            "WORLD_SIZE": str(world),
            "LOCAL_WORLD_SIZE": str(world),
            "GROUP_RANK": "0",
            "TORCHELASTIC_RUN_ID": "mvsself-test",  # Lightning then reads all of it as torchrun's
            "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT / "tests"), str(HERE), os.environ.get("PYTHONPATH")])),
            # two ranks on a small machine: one thread each, as a launcher would set
            "OMP_NUM_THREADS": "1",
        }
        report, log = out / f"rank{rank}.json", out / f"rank{rank}.log"
        args = [sys.executable, str(Path(__file__)), json.dumps({**job, "report": str(report)})]
        # output to files, not pipes: a rank blocked on a full pipe would stall the other at a collective
        with open(log, "w") as sink:
            procs.append((subprocess.Popen(args, env=env, stdout=sink, stderr=subprocess.STDOUT), report, log))
    try:
        for proc, _, _ in procs:
            proc.wait(timeout=WORKER_TIMEOUT_S)
    finally:
        for proc, _, _ in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    for rank, (proc, _, log) in enumerate(procs):
        assert proc.returncode == 0, f"rank {rank} exited {proc.returncode}:\n{log.read_text()[-4000:]}"
    return [json.loads(report.read_text()) for _, report, _ in procs]


def _without_times(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if "time/" not in k}


def _files(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and p.name != "manifest.json"
    }


# ----------------------------------------------------------------------------- the helpers alone


def test_shards_are_contiguous_balanced_and_cover_everything_once():
    items = list(range(10))
    parts = [dist.shard(items, r, 3) for r in range(3)]
    assert parts == [[0, 1, 2, 3], [4, 5, 6], [7, 8, 9]]
    assert dist.shard(items[:1], 1, 2) == [] and dist.shard(items[:1], 0, 2) == [0]
    assert dist.shard(items) == items  # one process: everything
    with pytest.raises(ValueError, match="outside"):
        dist.shard(items, 2, 2)


def test_helpers_make_no_distributed_call_in_one_process(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("a collective in a single process")

    for name in ("barrier", "broadcast", "broadcast_object_list", "all_gather_object"):
        monkeypatch.setattr(torch.distributed, name, forbidden)
    assert (dist.rank(), dist.world_size(), dist.is_distributed()) == (0, 1, False)
    assert dist.gather(lambda: 7) == [7] and dist.on_rank_zero(lambda: 8) == 8
    dist.barrier()
    dist.broadcast_module(nn.Linear(2, 2))
    with pytest.raises(KeyError):  # a failure is the caller's own exception, not a RankFailed
        dist.gather(lambda: {}["missing"])


def test_rank_zero_of_a_launch_is_read_from_the_launchers_environment():
    assert dist.launched_as_rank_zero({})
    assert not dist.launched_as_rank_zero({"RANK": "3", "LOCAL_RANK": "0"})  # torchrun, second node
    assert dist.launched_as_rank_zero({"RANK": "0", "LOCAL_RANK": "0"})
    assert not dist.launched_as_rank_zero({"LOCAL_RANK": "1", "NODE_RANK": "0"})  # Lightning's child process
    assert not dist.launched_as_rank_zero({"LOCAL_RANK": "0", "NODE_RANK": "1"})
    assert not dist.launched_as_rank_zero({"SLURM_NTASKS": "8", "SLURM_PROCID": "5"})
    assert dist.launched_as_rank_zero({"SLURM_NTASKS": "1", "SLURM_PROCID": "5"})  # an interactive allocation


# ----------------------------------------------------------------------------- a round on two ranks


@pytest.fixture(scope="module")
def two_ranks(three_scenes, tmp_path_factory):
    """A round made by two ranks (and rerun, and one that fails on rank 1), next to the same round in one process."""
    out = tmp_path_factory.mktemp("ddp_round")
    shared = out / "sharded" / "round1"
    # stale leftovers (no manifest) in rank 1's share, which it would skip as done: rank 0 must
    # remove them before any rank looks
    for name in ("infer/scan4/00000003_depth.pfm", "labels/scan4/00000003.pfm"):
        (shared / name).parent.mkdir(parents=True)
        (shared / name).write_bytes(b"stale")
    reports = _launch({"mode": "round", "data": str(three_scenes[0]), "out": str(shared)}, out)

    def forbidden(*args, **kwargs):
        raise AssertionError("a collective in a single process")

    dm = tiny_datamodule(three_scenes)
    with pytest.MonkeyPatch.context() as patch:
        for name in ("barrier", "broadcast", "broadcast_object_list", "all_gather_object"):
            patch.setattr(torch.distributed, name, forbidden)
        single = _labeler().run(SceneOracle(dm), dm, out / "single" / "round1", progress=False)
    return reports, single, shared, out / "single" / "round1"


def test_two_ranks_make_the_labels_and_metrics_of_one_process(two_ranks):
    reports, single, shared, alone = two_ranks
    for report in reports:
        assert report["labels_dir"] == str(shared / "labels")
        assert _without_times(report["metrics"]) == _without_times(single.metrics)
    assert reports[0]["metrics"] == reports[1]["metrics"]  # times too: rank 0's, broadcast
    assert single.metrics["coverage"] > 0.8
    # bit-identical files, every stage
    for stage in ("infer", "filter", "fuse", "surface", "labels"):
        sharded, one = _files(shared / stage), _files(alone / stage)
        assert sharded.keys() == one.keys(), stage
        assert all(sharded[name] == one[name] for name in one), stage
        manifest = json.loads((shared / stage / "manifest.json").read_text())
        expected = json.loads((alone / stage / "manifest.json").read_text())
        # rank 1 started from other weights: equal fingerprints say it inferred with rank 0's
        assert manifest["fingerprint"] == expected["fingerprint"], stage
        manifest["summary"].pop("seconds"), expected["summary"].pop("seconds")
        assert manifest["summary"] == expected["summary"], stage
    assert len(_files(shared / "labels")) == 24


def test_each_rank_does_its_own_share_and_only_rank_zero_writes_manifests(two_ranks):
    reports = two_ranks[0]
    inferred = [set(r["work"]["infer"]) for r in reports]
    assert inferred[0].isdisjoint(inferred[1]) and inferred[0] | inferred[1] == set(range(24))
    assert [len(r["work"]["filter"]) for r in reports] == [12, 12]
    for stage in ("fuse", "surface", "render"):
        assert [sorted(r["work"][stage]) for r in reports] == [["scan1", "scan2"], ["scan4"]], stage
    assert reports[0]["manifest_writes"] == 10 and reports[1]["manifest_writes"] == 0  # 5 stages x begin, finish


def test_a_finished_round_reruns_without_work_on_every_rank(two_ranks):
    for report in two_ranks[0]:
        assert report["rerun"]["work"] == {} and report["rerun"]["manifest_writes"] == 0
        assert report["rerun"]["metrics"] == report["metrics"]


def test_a_failure_on_one_rank_stops_both_instead_of_hanging(two_ranks):
    reports = two_ranks[0]
    assert reports[1]["failure"].startswith("FloatingPointError: scan4 view 7")
    assert reports[0]["failure"].startswith("RankFailed: rank 1: FloatingPointError: scan4 view 7")


# ----------------------------------------------------------------------------- Lightning DDP


TINY_SELF_TRAIN = [
    "task=self_train",
    "trainer=ddp",
    "trainer.accelerator=cpu",
    "trainer.devices=2",
    "trainer.sync_batchnorm=false",
    "+trainer.limit_val_batches=1",
    "model.n_planes=8",
    "model.feature_channels=[8,8]",
    "model.regularizer_channels=[4,4,4]",
    "pseudo.rounds=2",
    "pseudo.batches_per_epoch=2",
    # an untrained network: a loose filter, so that a surface and labels come out of it
    "pseudo.consistency.r_max=50",
    "pseudo.consistency.n_min=0",
    "pseudo.callback.labeler.surface.depth=6",
    "pseudo.callback.labeler.surface.min_points=10",
    "pseudo.callback.progress=false",
    "callbacks.progress_bar.refresh_rate=0",
]


def test_self_training_on_two_ddp_processes(tiny_synthetic, tmp_path):
    """``trainer=ddp`` on CPU (gloo) under torchrun's environment, through ``run_task`` as ``run.py`` calls it:
    both ranks make both rounds together, and rank 0 alone holds the run folder and writes its metrics.
    A non-finite loss on one rank is skipped (``on_nonfinite_loss=skip``) without stalling the other."""
    from support import generator_overrides

    root, generator = tiny_synthetic
    overrides = [*TINY_SELF_TRAIN, f"data.root={root}", *generator_overrides(generator), f"paths.output_dir={tmp_path}"]
    overrides.append("on_nonfinite_loss=skip")
    job = {"mode": "fit", "overrides": overrides, "run_dir": str(tmp_path), "nan_once_on_rank": 1}
    reports = _launch(job, tmp_path)
    seen = [(r["global_rank"], r["world_size"], r["strategy"]) for r in reports]
    assert seen == [(0, 2, "DDPStrategy"), (1, 2, "DDPStrategy")]
    assert reports[0]["backend"] == "gloo"
    # a group left to interpreter finalisation can abort a rank that did everything right (SIGABRT)
    assert not any(r["group_left_at_exit"] for r in reports)
    for report in reports:
        assert report["pseudo_dir"] == str(tmp_path / "pseudo" / "round2" / "labels")
        assert report["pseudo"] == reports[0]["pseudo"]  # every rank the same labels and round metrics
        assert report["steps"] == 4  # 2 batches of its own share per epoch, 2 epochs
        assert report["weights_finite"]
    assert [r["skipped"] for r in reports] == [0, 1]
    # the epoch's loss is the mean over both ranks' batches, the same on each (their shares differ)
    assert math.isfinite(reports[0]["epoch_loss"]) and reports[0]["epoch_loss"] == reports[1]["epoch_loss"]
    assert reports[0]["pseudo"]["pseudo/iter1/coverage"] > 0 and reports[0]["pseudo"]["pseudo/iter2/coverage"] > 0
    for name in ("iter1.pt", "iter2.pt", "self-last.ckpt"):
        assert (tmp_path / "checkpoints" / name).is_file(), name
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["pseudo/iter2/coverage"] == reports[0]["pseudo"]["pseudo/iter2/coverage"]
    assert (tmp_path / "config.yaml").is_file()
    labels = sorted((tmp_path / "pseudo" / "round2" / "labels" / "scan1").glob("*.pfm"))
    assert len(labels) == 8


# ----------------------------------------------------------------------------- evaluation


TINY_MODEL = ["model.n_planes=8", "model.feature_channels=[8,8]", "model.regularizer_channels=[4,4,4]"]


@pytest.fixture(scope="module")
def two_test_scans(tmp_path_factory):
    from mvsself.data.synthetic import generate_dataset

    cfg = tiny_generator(test_scans=[2, 5])
    root = tmp_path_factory.mktemp("two_test_scans")
    generate_dataset(root, cfg, progress=False)
    return root, cfg


@pytest.mark.slow  # minutes: `make test-slow` (CI runs it after `make test`)
def test_evaluation_on_two_ranks_scores_what_one_process_scores(two_test_scans, tmp_path):
    """``task=eval`` under torchrun: each rank its half of the held-out views and one whole test scan;
    the metrics, maps and clouds are one process's."""
    from support import generator_overrides

    root, generator = two_test_scans
    overrides = ["task=eval", "trainer.accelerator=cpu", *TINY_MODEL, f"data.root={root}"]
    overrides += generator_overrides(generator)
    torch.manual_seed(0)
    ckpt = tmp_path / "net.ckpt"
    torch.save({"state_dict": _instantiate_model(overrides).state_dict()}, ckpt)
    runs = {}
    for world in (1, 2):
        run_dir = tmp_path / f"world{world}"
        run_dir.mkdir()
        job = {"mode": "eval", "overrides": [*overrides, f"ckpt={ckpt}", f"paths.output_dir={run_dir}"]}
        runs[world] = _launch({**job, "run_dir": str(run_dir)}, run_dir, world=world)
    (one,), two = runs[1], runs[2]
    unseen = list(range(8))  # eval.unseen's scan 11, after the data's own: one scan, so rank 0's
    assert one["shares"] == {"held_out_views": 8, "test_views": [*range(16), *unseen]}
    assert [r["shares"] for r in two] == [
        {"held_out_views": 4, "test_views": [*range(8), *unseen]},  # scan2, scan11
        {"held_out_views": 4, "test_views": list(range(8, 16))},  # scan5
    ]
    assert not any(r["group_left_at_exit"] for r in two)
    assert two[0]["metrics"] == two[1]["metrics"]  # every rank all the metrics
    expected = one["metrics"]
    assert {"depth/abs_err", "test/depth/abs_err", "pcd/overall", "gt_free/consistent"} <= set(expected)
    assert "test/scan2/gt_free/consistent" in expected and "test/scan5/gt_free/consistent" in expected
    assert "unseen/test/scan11/gt_free/consistent" in expected and "unseen/pcd/overall" in expected
    assert two[0]["metrics"].keys() == expected.keys()
    for key, value in expected.items():  # the held-out sums are added in another order
        assert two[0]["metrics"][key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    one_files, two_files = _files(tmp_path / "world1" / "eval"), _files(tmp_path / "world2" / "eval")
    assert one_files.keys() == two_files.keys() and {"scan2.ply", "scan5.ply"} <= set(one_files)
    assert all(one_files[name] == two_files[name] for name in one_files)
    assert (tmp_path / "world2" / "report.md").is_file() and (tmp_path / "world2" / "metrics.json").is_file()


def _instantiate_model(overrides: list[str]) -> nn.Module:
    import hydra
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(CONF), version_base="1.3"):
        return hydra.utils.instantiate(compose("config", overrides=overrides).model)


# ----------------------------------------------------------------------------- the worker


def _fit(job: dict) -> dict:
    from hydra import compose, initialize_config_dir

    from mvsself.tasks import run_task
    from mvsself.tasks import self_train as task

    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=job["overrides"])
    built = {}
    build_trainer = task.build_trainer

    def keep(*args, **kwargs):
        built["trainer"] = build_trainer(*args, **kwargs)
        return built["trainer"]

    task.build_trainer = keep
    skipped = []
    if job.get("nan_once_on_rank") == int(os.environ["RANK"]):  # one non-finite loss on this rank's first batch
        from mvsself.systems.base import MVSModule

        checked_total = MVSModule.checked_total

        def poisoned(self, terms, batch):
            if not skipped:
                terms = {**terms, "total": terms["total"] * float("nan")}
            total = checked_total(self, terms, batch)
            skipped.append(not bool(torch.isfinite(terms["total"])))
            return total

        MVSModule.checked_total = poisoned
    metrics = run_task(cfg, Path(job["run_dir"]))
    trainer = built["trainer"]
    return {
        "global_rank": trainer.global_rank,
        "world_size": trainer.world_size,
        "strategy": type(trainer.strategy).__name__,
        "backend": trainer.strategy.process_group_backend,
        "group_left_at_exit": torch.distributed.is_initialized(),
        "pseudo_dir": trainer.datamodule.pseudo_dir,
        "pseudo": _without_times({k: v for k, v in metrics.items() if k.startswith("pseudo/")}),
        "steps": trainer.global_step,
        "skipped": sum(skipped),
        "epoch_loss": float(trainer.callback_metrics["train/total_epoch"]),
        "weights_finite": all(bool(torch.isfinite(p).all()) for p in trainer.lightning_module.parameters()),
    }


def _eval(job: dict) -> dict:
    from hydra import compose, initialize_config_dir

    from mvsself.tasks import evaluate, held_out, run_task

    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=job["overrides"])
    shares: dict = {}
    predict, evaluate_depth = evaluate.predict_depths, held_out.evaluate_depth

    def predicting(*args, **kwargs):
        shares.setdefault("test_views", []).extend(kwargs["indices"])  # one call per test scan
        return predict(*args, **kwargs)

    def on_held_out(net, loader, *args, **kwargs):
        shares["held_out_views"] = len(loader.dataset)
        return evaluate_depth(net, loader, *args, **kwargs)

    evaluate.predict_depths, held_out.evaluate_depth = predicting, on_held_out
    metrics = run_task(cfg, Path(job["run_dir"]))
    return {
        "metrics": _without_times(metrics),
        "shares": shares,
        "group_left_at_exit": torch.distributed.is_initialized(),
    }


def _worker(job: dict) -> None:
    import torch.distributed as td

    from mvsself.pseudo import stages
    from mvsself.pseudo.manifest import StageDir

    if job["mode"] in ("fit", "eval"):
        Path(job["report"]).write_text(json.dumps((_fit if job["mode"] == "fit" else _eval)(job), default=str))
        return
    td.init_process_group("gloo")  # env://, as torchrun leaves it
    rank = td.get_rank()
    work: dict[str, list] = {}
    writes = [0]

    def recording(stage_class):
        run = stage_class.run

        def wrapped(self, items):
            work.setdefault(self.name, []).extend(item.name if hasattr(item, "name") else item for item in items)
            yield from run(self, items)

        stage_class.run = wrapped

    for stage_class in (stages.InferStage, stages.FilterStage, stages.FuseStage, stages.SurfaceStage):
        recording(stage_class)
    recording(stages.LabelStage)
    write = StageDir._write

    def counted(self, *args, **kwargs):
        writes[0] += 1
        return write(self, *args, **kwargs)

    StageDir._write = counted

    dm = tiny_datamodule((job["data"], tiny_generator(train_scans=[1, 2, 4], val_scans=[], test_scans=[])))
    report: dict = {}
    if job["mode"] == "round":
        net = SceneOracle(dm)
        with torch.no_grad():
            net.weight += rank  # other weights on rank 1: the round must use rank 0's
        result = _labeler().run(net, dm, job["out"], progress=False)
        report.update(
            labels_dir=str(result.labels_dir), metrics=result.metrics, work=dict(work), manifest_writes=writes[0]
        )
        work.clear()
        writes[0] = 0
        again = _labeler().run(net, dm, job["out"], progress=False)
        report["rerun"] = {"metrics": again.metrics, "work": dict(work), "manifest_writes": writes[0]}
        try:
            _labeler().run(SceneOracle(dm, nan_at=("scan4", 7)), dm, job["out"] + "_nan", progress=False)
        except Exception as error:
            report["failure"] = f"{type(error).__name__}: {error}"
    Path(job["report"]).write_text(json.dumps(report, default=str))
    td.destroy_process_group()


if __name__ == "__main__":
    _worker(json.loads(sys.argv[1]))
