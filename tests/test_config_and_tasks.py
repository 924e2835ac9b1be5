"""Every config composes and instantiates; the command line and tasks behave as documented."""

import json
import math
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf, open_dict

from mvsself.tasks import TASKS, run_task

from support import CONF, ROOT, generator_overrides

GROUPS = [
    "data",
    "model",
    "loss",
    "optim",
    "pseudo",
    "eval",
    "trainer",
    "callbacks",
    "logger",
    "paths",
    "experiment",
    "sweep",
    "hydra",
]


def _compose(overrides=()):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def _options(group):
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def test_all_groups_exist():
    assert all((CONF / g).is_dir() for g in GROUPS)


@pytest.mark.parametrize("option", _options("data"))
def test_every_data_config_instantiates(option, tmp_path):
    cfg = _compose([f"data={option}", f"paths.output_dir={tmp_path}"])
    datamodule = instantiate(cfg.data, _convert_="all")
    assert hasattr(datamodule, "train_dataloader")


@pytest.mark.parametrize("group", ["trainer", "callbacks", "logger"])
def test_every_lightning_config_instantiates(group, tmp_path):
    for option in _options(group):
        cfg = _compose([f"{group}={option}", f"paths.output_dir={tmp_path}"])
        if group == "trainer" and cfg.trainer.accelerator == "gpu":
            continue  # needs a GPU; composes fine
        node = cfg[group]
        built = instantiate(node) if "_target_" in node else {k: instantiate(v) for k, v in node.items()}
        assert built is not None


def test_cfg_job_shows_the_groups():
    out = subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "--cfg", "job"], capture_output=True, text=True, check=True
    ).stdout
    job = OmegaConf.create(out)
    for key in ["paths", "data", "model", "loss", "pseudo", "trainer", "callbacks", "logger", "task", "seed"]:
        assert key in job, key
    help_text = subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "--help"], capture_output=True, text=True, check=True
    ).stdout
    for group in GROUPS[:-1]:
        if any((CONF / group).glob("*.yaml")):
            assert f"{group}:" in help_text


def test_the_command_line_imports_neither_torch_nor_lightning_until_a_task_runs():
    # --help and --cfg answer without them (seconds saved on every call); a task's module brings them
    check = (
        "import sys, mvsself.cli, mvsself.tasks, mvsself.tasks.devices; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'lightning', 'pytorch_lightning')))"
    )
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_generate_task_writes_dataset_config_and_metrics(tmp_path):
    data = tmp_path / "data"
    cfg = _compose(
        [
            "task=generate",
            f"data.root={data}",
            "data.generator.n_views=4",
            "data.generator.n_pair_sources=2",
            "data.generator.train_scans=[7]",
            "data.generator.val_scans=[]",
            "data.generator.test_scans=[]",
            "data.generator.image_size=[32,24]",
            "data.generator.n_lights=1",
            "data.generator.test_light=0",
        ]
    )
    metrics = run_task(cfg, run_dir=tmp_path / "run")
    assert (data / "Depths/scan7_train/depth_map_0003.pfm").is_file()
    saved = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert saved["data/scans_generated"] == 1 and saved["time/generate_s"] > 0 and saved == metrics
    assert OmegaConf.load(tmp_path / "run" / "config.yaml").data.root == str(data)


def test_generate_needs_synthetic_data(tmp_path):
    cfg = _compose(["task=generate", "data=dtu_scan24"])
    with pytest.raises(ValueError, match="use data=synthetic"):
        run_task(cfg, run_dir=tmp_path)


def test_a_failed_task_leaves_metrics_with_the_error(tmp_path):
    cfg = _compose(["task=summary"])
    with pytest.raises(ValueError, match=r"summary\.dir"):
        run_task(cfg, run_dir=tmp_path)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    # refused before the task's module is imported (tasks/preflight.py): an InputError, a ValueError
    assert "time/summary_s" in saved and saved["error"].startswith("InputError: task=summary reads")


def test_unknown_task(tmp_path):
    cfg = _compose()
    with open_dict(cfg):
        cfg.task = "dance"
    with pytest.raises(ValueError, match="unknown task 'dance'"):
        run_task(cfg, run_dir=tmp_path)
    tasks = {"generate", "train_unsup", "train_sup", "self_train", "pseudo", "eval", "pipeline", "control", "summary"}
    assert set(TASKS) == tasks | {"sfm", "import_colmap"}


@pytest.mark.parametrize(("key", "value"), [("weights", "warm"), ("loss", "l2")])
def test_self_training_choices_are_refused_before_any_work(tmp_path, key, value):
    cfg = _compose([f"pseudo.{key}={value}", f"data.root={tmp_path / 'nothing'}"])
    with pytest.raises(ValueError, match=rf"pseudo\.{key} must be one of .*got '{value}'"):
        run_task(cfg, run_dir=tmp_path / "run")
    assert not (tmp_path / "nothing").exists()  # no data generated, nothing trained


def test_the_optimized_metric_is_what_a_sweeper_reads():
    from mvsself.tasks.runner import objective

    cfg = _compose(["optimized_metric=iter2/pcd/overall"])
    assert objective(cfg, {"iter2/pcd/overall": 1.25, "init/pcd/overall": 2.0}) == 1.25
    for failed in ({}, {"iter2/pcd/overall": math.nan}):  # a failed trial, not a crash of the sweep
        assert objective(cfg, failed) is None
    assert objective(_compose(), {"iter2/pcd/overall": 1.25}) is None


def test_train_unsup_runs_and_reports_before_and_after(tiny_synthetic, tmp_path):
    root, generator = tiny_synthetic
    cfg = _compose(
        [
            "task=train_unsup",
            f"data.root={root}",
            *generator_overrides(generator),
            "model.n_planes=16",
            "trainer.max_steps=2",
            "+trainer.limit_val_batches=2",
            "callbacks.progress_bar.refresh_rate=0",
        ]
    )
    metrics = run_task(cfg, run_dir=tmp_path)
    for prefix in ("before/", ""):
        assert 0 < metrics[f"{prefix}depth/abs_err"] < 1000
        assert 0 <= metrics[f"{prefix}depth/within_8"] <= 1
    assert metrics["data/scans_generated"] == 0  # the fixture's data was reused, not regenerated
    assert (tmp_path / "checkpoints" / "unsup_final.pt").is_file()
    assert (tmp_path / "checkpoints" / "unsup-last.ckpt").is_file()


TINY_PIPELINE = [
    "model.n_planes=16",
    "trainer.max_steps=1",
    "+trainer.limit_val_batches=1",
    "callbacks.progress_bar.refresh_rate=0",
    "pseudo.batches_per_epoch=1",
    "pseudo.callback.labeler.surface.depth=6",
    "pseudo.callback.progress=false",
]


@pytest.mark.slow  # about a minute: `make test-slow` (CI runs it after `make test`)
def test_pipeline_runs_end_to_end_reports_every_stage_and_resumes(tiny_synthetic, tmp_path, monkeypatch):
    root, generator = tiny_synthetic
    cfg = _compose([f"data.root={root}", *generator_overrides(generator), *TINY_PIPELINE, "logger=[csv,tensorboard]"])
    metrics = run_task(cfg, run_dir=tmp_path)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for stage in ("init", "iter1", "iter2"):
        assert saved[f"{stage}/depth/abs_err"] > 0, stage
        assert f"{stage}/pcd/overall" in saved and f"{stage}/pcd/fscore" in saved
        assert (tmp_path / "eval" / stage / "scan2.ply").is_file()
    assert not any(k.startswith("init/before/") for k in saved)  # no untrained evaluation in the pipeline
    for k in (1, 2):
        assert 0 <= saved[f"pseudo/iter{k}/coverage"] <= 1
        assert f"pseudo/iter{k}/time/infer_s" in saved
    assert saved["time/init_s"] > 0 and saved["time/pipeline_s"] >= saved["time/init_s"] + saved["time/eval_s"]
    for stage in ("init", "iter2"):  # the unseen scene (eval.unseen), scored at every stage, and by region
        assert saved[f"{stage}/unseen/test/depth/abs_err"] > 0 and f"{stage}/unseen/pcd/overall" in saved
        assert f"{stage}/unseen/test/regions/objects/median_bias" in saved
        assert f"{stage}/test/regions/edges/abs_err" in saved
    assert (tmp_path / "eval" / "iter2" / "unseen" / "scan11.ply").is_file()
    report = (tmp_path / "report.md").read_text()
    assert "| iter2 |" in report and "Pseudo labels per round" in report
    assert "## Unseen scene" in report and "- **iter2 against init**" in report
    assert (tmp_path / "report_stages.png").is_file() and "report_overview.png" in report
    assert (tmp_path / "report_overview.png").is_file()
    assert (tmp_path / "eval" / "iter2" / "maps" / "scan2" / "00000000_depth.png").is_file()
    _lightning_checkpoints_load_alone(tmp_path / "checkpoints")
    _tensorboard_has_maps_and_rounds(tmp_path / "tb" / "self")
    # a rerun into the same folder trains nothing again and reuses every stage's evaluation
    import mvsself.tasks.pipeline as pipeline

    evaluated = []
    real_evaluate = pipeline.evaluate_model
    monkeypatch.setattr(pipeline, "evaluate_model", lambda *a, **k: evaluated.append(a[4]) or real_evaluate(*a, **k))
    again = run_task(cfg, run_dir=tmp_path)
    assert evaluated == []
    assert again["iter2/depth/abs_err"] == metrics["iter2/depth/abs_err"]
    assert "init/before/depth/abs_err" not in again
    assert again["time/self_train_s"] < metrics["time/self_train_s"]
    # other evaluation settings: every stage is evaluated again
    with open_dict(cfg):
        cfg.eval.max_dist = 10.0
    run_task(cfg, run_dir=tmp_path)
    stages = ["init", "iter1", "iter2"]
    assert evaluated == [*stages, *(f"{stage} (unseen)" for stage in stages)]


def _tensorboard_has_maps_and_rounds(events_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(events_dir), size_guidance={"images": 0, "scalars": 0}).Reload()
    (image,) = events.Tags()["images"]  # the first validation view, scan 3 of the tiny data
    assert image == "val/maps/scan3" and events.Images(image)[0].width == 3 * 64  # depth | confidence | error
    assert [e.step for e in events.Images(image)] == [1, 2]  # a validation each outer iteration
    assert len(events.Scalars("pseudo/coverage")) == 2 and "val/depth/abs_err" in events.Tags()["scalars"]


def _lightning_checkpoints_load_alone(checkpoints):
    """Each stage's Lightning checkpoint rebuilds its module from the hyperparameters it holds, and holds the
    weights the stage saved as plain weights."""
    import torch

    from mvsself.systems import PseudoSupervisedMVSModule, UnsupervisedMVSModule

    for system, name, weights in (
        (UnsupervisedMVSModule, "unsup-last.ckpt", "unsup_final.pt"),
        (PseudoSupervisedMVSModule, "self-last.ckpt", "iter2.pt"),
    ):
        module = system.load_from_checkpoint(checkpoints / name, map_location="cpu")
        assert module.hparams["net"]["n_planes"] == 16 and module.hparams["optimizer"]["_partial_"]
        saved = torch.load(checkpoints / weights, weights_only=True)["state_dict"]
        assert all(torch.equal(saved[k], v) for k, v in module.net.state_dict().items()), name


def _sweep_pseudo_rounds(tiny_synthetic, tmp_path, sweep_args: list[str]):
    """``run.py -m task=pseudo`` with a random small network on the tiny data -> (sweep folder, job folders)."""
    import torch

    from mvsself.models import CVPMVSNet

    root, generator = tiny_synthetic
    ckpt = tmp_path / "net.ckpt"
    torch.manual_seed(0)
    torch.save({"state_dict": CVPMVSNet(n_planes=16).state_dict()}, ckpt)
    sweep_dir = tmp_path / "sweep"
    args = [
        "-m",
        "task=pseudo",
        f"ckpt={ckpt}",
        f"data.root={root}",
        *generator_overrides(generator),
        "model.n_planes=16",
        "pseudo.callback.labeler.surface.depth=6",
        "pseudo.callback.progress=false",
        *sweep_args,
        f"hydra.sweep.dir={sweep_dir}",
    ]
    subprocess.run([sys.executable, str(ROOT / "run.py"), *args], check=True, capture_output=True, text=True)
    return sweep_dir, sorted(p for p in sweep_dir.iterdir() if p.is_dir() and p.name.isdigit())


@pytest.mark.slow  # minutes: `make test-slow` (CI runs it after `make test`)
def test_pseudo_task_sweeps_r_max_and_n_min_one_job_per_pair(tiny_synthetic, tmp_path):
    # -1: a bad job, which must not end the sweep
    sweep_dir, jobs = _sweep_pseudo_rounds(
        tiny_synthetic, tmp_path, ["pseudo.consistency.r_max=5,50,-1", "pseudo.consistency.n_min=0,2"]
    )
    assert len(jobs) == 6
    seen = {}
    for job in jobs:
        cfg = OmegaConf.load(job / "config.yaml")
        metrics = json.loads((job / "metrics.json").read_text())
        if cfg.pseudo.consistency.r_max < 0:
            assert "r_max must be positive" in metrics["error"]
            continue
        seen[(cfg.pseudo.consistency.r_max, cfg.pseudo.consistency.n_min)] = metrics["pseudo/iter1/kept_fraction"]
    assert set(seen) == {(5.0, 0), (5.0, 2), (50.0, 0), (50.0, 2)}
    # a looser filter keeps more: larger r_max, smaller n_min
    assert seen[(50.0, 0)] >= seen[(5.0, 0)] >= seen[(5.0, 2)]
    assert seen[(50.0, 0)] >= seen[(50.0, 2)]
    summary = run_task(_compose(["task=summary", f"summary.dir={sweep_dir}"]), run_dir=tmp_path / "summary")
    assert summary["summary/jobs"] == 6 and summary["summary/failed"] == 2
    table = (sweep_dir / "summary.md").read_text()
    assert (
        "pseudo.consistency.r_max" in table
        and "pseudo.consistency.n_min" in table
        and "r_max must be positive" in table
    )
    assert (sweep_dir / "summary.csv").read_text().count("\n") == 7
    assert (sweep_dir / "summary_heatmap.png").is_file()


@pytest.mark.slow  # a minute: `make test-slow`
def test_an_optuna_sweep_searches_r_max_and_n_min_by_the_optimized_metric(tiny_synthetic, tmp_path):
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper", reason="the sweep extra: pip install -e '.[sweep]'")
    searching = [
        "sweep=optuna",
        "optimized_metric=pseudo/iter1/kept_fraction",
        "hydra.sweeper.direction=maximize",
        "hydra.sweeper.n_trials=2",
        "pseudo.consistency.r_max=interval(5.0, 50.0)",
    ]
    sweep_dir, jobs = _sweep_pseudo_rounds(tiny_synthetic, tmp_path, searching)
    assert len(jobs) == 2
    kept = {}
    for job in jobs:
        cfg = OmegaConf.load(job / "config.yaml")
        assert 5.0 <= cfg.pseudo.consistency.r_max <= 50.0 and 1 <= cfg.pseudo.consistency.n_min <= 3
        kept[job.name] = json.loads((job / "metrics.json").read_text())["pseudo/iter1/kept_fraction"]
    best = OmegaConf.load(sweep_dir / "optimization_results.yaml")
    assert best.best_value == pytest.approx(max(kept.values()))
    summary = run_task(_compose(["task=summary", f"summary.dir={sweep_dir}"]), run_dir=tmp_path / "summary")
    assert summary["summary/jobs"] == 2 and summary["summary/failed"] == 0


def test_train_sup_is_the_supervised_bound_on_ground_truth(tiny_synthetic, tmp_path):
    root, generator = tiny_synthetic
    base = [f"data.root={root}", *generator_overrides(generator), "model.n_planes=16", "trainer.max_steps=2"]
    base += ["+trainer.limit_val_batches=1", "callbacks.progress_bar.refresh_rate=0"]
    with pytest.raises(ValueError, match=r"depth_source\.train=gt"):
        run_task(_compose(["task=train_sup", *base]), run_dir=tmp_path / "none")
    metrics = run_task(_compose(["task=train_sup", "data.depth_source.train=gt", *base]), run_dir=tmp_path / "gt")
    assert metrics["depth/abs_err"] > 0
    assert (tmp_path / "gt" / "checkpoints" / "sup_final.pt").is_file()


@pytest.mark.parametrize("option", _options("pseudo"))
def test_every_pseudo_preset_builds_its_callback(option, tmp_path):
    from mvsself.callbacks import PseudoLabelCallback

    cfg = _compose([f"pseudo={option}", f"paths.output_dir={tmp_path}"])
    callback = instantiate(cfg.pseudo.callback)
    assert isinstance(callback, PseudoLabelCallback)
    assert callback.max_epochs == cfg.pseudo.rounds * cfg.pseudo.epochs_per_round
    consistency = callback.labeler.consistency
    assert consistency.r_max == cfg.pseudo.consistency.r_max and consistency.n_min == cfg.pseudo.consistency.n_min


@pytest.mark.parametrize("option", _options("sweep"))
def test_every_sweep_preset_names_real_parameters(option):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[f"sweep={option}"], return_hydra_config=True)
    params = cfg.hydra.sweeper.params
    assert params
    for key, values in params.items():
        assert OmegaConf.select(cfg, key) is not None, key
        assert len(str(values).split(",")) > 1


def test_the_gap_the_labels_close_is_measured_against_more_unsupervised_steps():
    from mvsself.tasks.control import gap_closed

    metrics = {"unsup/pcd/overall": 1.0, "labels/pcd/overall": 0.7, "truth/pcd/overall": 0.6}
    metrics |= {"unsup/depth/abs_err": 8.0, "labels/depth/abs_err": 9.0, "truth/depth/abs_err": 6.0}
    metrics |= {"unsup/test/scan5/pcd/overall": 0.5, "labels/test/scan5/pcd/overall": 0.5}
    metrics |= {"truth/test/scan5/pcd/overall": 0.6, "init/pcd/overall": 2.0}
    gaps = gap_closed(metrics)
    assert gaps["gap_closed/pcd/overall"] == pytest.approx(0.75)  # three quarters of the way to the truth
    assert gaps["gap_closed/depth/abs_err"] == pytest.approx(-0.5)  # worse than more unsupervised steps
    assert math.isnan(gaps["gap_closed/test/scan5/pcd/overall"])  # the truth is no better: no gap to close
    assert "gap_closed/pcd/acc" not in gaps  # not every arm has it


def test_control_trains_three_arms_from_one_initialisation_and_resumes(tiny_synthetic, tmp_path):
    root, generator = tiny_synthetic
    cfg = _compose(["task=control", f"data.root={root}", *generator_overrides(generator), *TINY_PIPELINE])
    metrics = run_task(cfg, run_dir=tmp_path)
    for arm in ("init", "unsup", "labels", "truth"):
        assert metrics[f"{arm}/depth/abs_err"] > 0 and f"{arm}/pcd/overall" in metrics, arm
    for name in ("unsup_final", "control_unsup", "iter1", "control_truth"):
        assert (tmp_path / "checkpoints" / f"{name}.pt").is_file(), name
    assert "gap_closed/depth/abs_err" in metrics and "labels/pseudo/coverage" in metrics
    assert 0 <= metrics["labels/pseudo/coverage"] <= 1
    assert "| truth |" in (tmp_path / "report.md").read_text()
    trained = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "checkpoints").glob("*.pt")}
    again = run_task(cfg, run_dir=tmp_path)  # every arm and evaluation kept, the round's measures too
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "checkpoints").glob("*.pt")} == trained
    assert again["time/unsup_s"] == metrics["time/unsup_s"] > 0  # the time it took when it was trained
    assert again["truth/pcd/overall"] == metrics["truth/pcd/overall"]
    assert again["labels/pseudo/coverage"] == metrics["labels/pseudo/coverage"]


@pytest.mark.slow  # about a minute: a control job, then a label strategy's arm against it
def test_a_label_strategy_arm_is_compared_with_a_finished_control_run(tiny_synthetic, tmp_path):
    root, generator = tiny_synthetic
    base = ["task=control", f"data.root={root}", *generator_overrides(generator), *TINY_PIPELINE]
    metrics = run_task(_compose([*base, "control.evaluate_init=false"]), run_dir=tmp_path)

    # another label strategy's arm alone, against this run's unsupervised and ground-truth arms
    init = tmp_path / "checkpoints" / "unsup_final.pt"
    soft = [f"ckpt={init}", "pseudo/labels=soft", "control.arms=[labels]", f"control.compare_with={tmp_path}"]
    soft_cfg_overrides = [*base, *soft]
    soft_cfg = _compose(soft_cfg_overrides)
    compared = run_task(soft_cfg, run_dir=tmp_path / "soft")
    assert not (tmp_path / "soft" / "checkpoints" / "control_unsup.pt").exists()
    assert compared["unsup/pcd/overall"] == metrics["unsup/pcd/overall"] and "labels/pseudo/spread_median" in compared
    assert list((tmp_path / "soft" / "pseudo").rglob("labels/*/*_spread.pfm"))  # its own labels, with spreads
    assert "gap_closed/pcd/overall" in compared and "| truth |" in (tmp_path / "soft" / "report.md").read_text()
    other_seed = _compose([*soft_cfg_overrides, "seed=7"])
    with pytest.raises(ValueError, match="seed=1"):
        run_task(other_seed, run_dir=tmp_path / "other")
    unshifted_at_test = _compose([*soft_cfg_overrides, "eval.shift=false"])  # scored by another test-time fusion
    with pytest.raises(ValueError, match=r"eval\.shift=True, this run False"):
        run_task(unshifted_at_test, run_dir=tmp_path / "unshifted")
