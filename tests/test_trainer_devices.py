"""What a run may ask of its device, refused or adapted at start-up (mvsself.tasks.devices); CPU-only checks
of the GPU settings."""

import logging
import subprocess
import sys

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.types import RunMode
from hydra.utils import instantiate
from omegaconf import open_dict

from mvsself.tasks import run_task
from mvsself.tasks.devices import (
    NONDETERMINISTIC_CUDA_OPS,
    LaunchError,
    check_launch,
    check_training_devices,
    is_ddp,
    trainer_settings,
)

from support import CONF, ROOT


def _compose(overrides=(), hydra=False):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=hydra)


# ----------------------------------------------------------------------------- the presets' keys
@pytest.mark.parametrize("preset", ["cpu", "gpu", "ddp"])
def test_the_documented_overrides_compose_with_every_trainer_preset(preset):
    """docs/method.md: `trainer=gpu trainer.max_steps=...`; every preset has the keys, so no `++` is needed."""
    cfg = _compose([f"trainer={preset}", "trainer.max_steps=1000", "trainer.precision=bf16-mixed"])
    assert cfg.trainer.max_steps == 1000 and cfg.trainer.precision == "bf16-mixed"
    assert (
        _compose([f"trainer={preset}", "trainer.deterministic=true", "trainer.benchmark=false"]).trainer.benchmark
        is False
    )


def test_the_gpu_presets_benchmark_cudnn_and_the_cpu_one_keeps_lightnings_default():
    assert _compose(["trainer=gpu"]).trainer.benchmark is True
    assert _compose(["trainer=ddp"]).trainer.benchmark is True
    cpu = _compose(["trainer=cpu"]).trainer
    assert cpu.benchmark is None and cpu.max_steps == 150 and cpu.precision == "32-true"


# ----------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("preset", ["gpu", "ddp"])
def test_deterministic_on_gpu_trains_warn_only_and_says_it_is_not_bit_reproducible(preset, caplog):
    cfg = _compose([f"trainer={preset}", "trainer.deterministic=true"])
    with caplog.at_level(logging.WARNING, logger="mvsself.tasks.devices"):
        assert trainer_settings(cfg) == {"deterministic": "warn", "benchmark": False}
    assert "not bit-reproducible on GPU" in caplog.text
    assert all(op.split(" (")[0] in caplog.text for op in NONDETERMINISTIC_CUDA_OPS)
    assert [op.split(" (")[0] for op in NONDETERMINISTIC_CUDA_OPS] == [
        "grid_sample",
        "bicubic upsampling",
        "reflection padding",
    ]
    assert trainer_settings(_compose([f"trainer={preset}"])) == {}  # not asked: nothing changes


def test_deterministic_with_accelerator_auto_follows_whether_a_gpu_is_here(monkeypatch):
    cfg = _compose(["trainer.accelerator=auto", "trainer.deterministic=true"])
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert trainer_settings(cfg)["deterministic"] == "warn"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert trainer_settings(cfg) == {}


def test_deterministic_on_cpu_is_used_as_it_is():
    """(tests/systems: a training step runs under torch.use_deterministic_algorithms(True) on CPU.)"""
    assert trainer_settings(_compose(["trainer.deterministic=true"])) == {}


def test_lightning_takes_the_warn_only_setting(tmp_path):
    cfg = _compose(["trainer.deterministic=true", f"paths.output_dir={tmp_path}"])
    try:
        instantiate(cfg.trainer, logger=False, deterministic="warn", benchmark=False)
        assert torch.are_deterministic_algorithms_enabled()
        assert torch.is_deterministic_algorithms_warn_only_enabled()
    finally:
        torch.use_deterministic_algorithms(False)


# ----------------------------------------------------------------------------- precision
@pytest.mark.parametrize("precision", ["32", "32-true", "bf16-mixed", "16-mixed", "bf16", "16"])
def test_full_and_mixed_precisions_train(precision):
    check_training_devices(_compose(["task=train_unsup", f"trainer.precision={precision}"]))


@pytest.mark.parametrize("precision", ["bf16-true", "16-true", "64-true", "64", "transformer-engine"])
def test_other_precisions_are_refused_before_any_work_naming_the_alternatives(tmp_path, precision):
    cfg = _compose(["task=train_unsup", f"trainer.precision={precision}", f"data.root={tmp_path / 'nothing'}"])
    with pytest.raises(ValueError, match=rf"trainer\.precision={precision} is not supported") as error:
        run_task(cfg, run_dir=tmp_path / "run")
    assert "bf16-mixed" in str(error.value) and "model.conv_autocast=bfloat16" in str(error.value)
    assert not (tmp_path / "nothing").exists()  # no data generated, nothing trained
    check_training_devices(_compose(["task=eval", f"trainer.precision={precision}"]))  # trains nothing


@pytest.mark.parametrize("name", ["float16", "half"])
def test_float16_convolutions_train_only_with_lightnings_gradient_scaler(tmp_path, name):
    cfg = _compose(["task=train_unsup", f"model.conv_autocast={name}", f"data.root={tmp_path / 'nothing'}"])
    with pytest.raises(ValueError, match=rf"model\.conv_autocast={name} does not train.*trainer\.precision=16-mixed"):
        run_task(cfg, run_dir=tmp_path / "run")
    assert not (tmp_path / "nothing").exists()
    check_training_devices(_compose(["task=pipeline", f"model.conv_autocast={name}", "trainer.precision=16-mixed"]))
    check_training_devices(_compose(["task=eval", f"model.conv_autocast={name}"]))  # inference: fine
    for other in ("bfloat16", "auto", "null"):
        check_training_devices(_compose(["task=self_train", f"model.conv_autocast={other}"]))


def test_a_bf16_mixed_lightning_fit_trains_on_cpu(tiny_synthetic, tmp_path):
    import lightning as L

    from mvsself.losses import SynthesisLoss
    from mvsself.models import CVPMVSNet
    from mvsself.systems import UnsupervisedMVSModule

    from support import tiny_datamodule

    weights = {"gradient": 1.0, "ssim": 1.0, "perceptual": 0.0, "smoothness": 0.1}
    torch.manual_seed(0)
    module = UnsupervisedMVSModule(CVPMVSNet(n_planes=8), SynthesisLoss(weights), optimizer=torch.optim.Adam)
    before = [p.detach().clone() for p in module.net.parameters()]
    trainer = L.Trainer(
        accelerator="cpu",
        precision="bf16-mixed",
        max_steps=1,
        limit_val_batches=0,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=tmp_path,
    )
    trainer.fit(module, datamodule=tiny_datamodule(tiny_synthetic))
    assert trainer.global_step == 1
    assert torch.isfinite(trainer.callback_metrics["train/total_step"])
    after = list(module.net.parameters())
    assert all(p.dtype == torch.float32 for p in after)
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))


# ----------------------------------------------------------------------------- DDP under -m
def _multirun(overrides, launcher=None):
    cfg = _compose(overrides, hydra=True)
    with open_dict(cfg):
        cfg.hydra.mode = RunMode.MULTIRUN
        if launcher is not None:
            cfg.hydra.launcher = {"_target_": launcher}
    return cfg


def test_ddp_under_multirun_is_refused_naming_the_ways_that_work():
    cfg = _multirun(["trainer=ddp"])
    with pytest.raises(LaunchError, match="cannot run under -m") as error:
        check_launch(cfg, cfg.hydra)
    for way in ("without -m", "torchrun", "srun", "hydra/launcher=slurm"):
        assert way in str(error.value), way
    several = _multirun(["trainer=gpu", "trainer.devices=2"])  # Lightning makes the auto strategy DDP
    with pytest.raises(LaunchError):
        check_launch(several, several.hydra)


def test_ddp_runs_alone_under_submitits_slurm_jobs_and_single_device_sweeps_run():
    slurm = _multirun(["trainer=ddp"], "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher")
    check_launch(slurm, slurm.hydra)  # each job's processes are SLURM tasks: Lightning spawns none
    alone = _compose(["trainer=ddp"], hydra=True)
    with open_dict(alone):
        alone.hydra.mode = RunMode.RUN
    check_launch(alone, alone.hydra)
    check_launch(alone, None)  # called from code, outside Hydra
    for overrides in (["trainer=cpu"], ["trainer=gpu"], ["trainer=gpu", "trainer.devices=[3]"]):
        cfg = _multirun(overrides)
        check_launch(cfg, cfg.hydra)
    assert is_ddp({"strategy": "ddp_spawn"}) and is_ddp({"devices": "0,1", "accelerator": "gpu"})
    assert not is_ddp({"strategy": "auto", "devices": 1}) and is_ddp({"devices": 1, "num_nodes": 2})


def test_the_command_line_refuses_a_ddp_sweep_before_any_job_works(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "run.py"),
            "-m",
            "task=train_unsup",
            "trainer=ddp",
            "seed=1,2",
            f"data.root={tmp_path / 'nothing'}",
            f"hydra.sweep.dir={tmp_path / 'sweep'}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode != 0
    assert "cannot run under -m" in result.stderr and "hydra/launcher=slurm" in result.stderr
    assert not (tmp_path / "nothing").exists()
    assert not list((tmp_path / "sweep").glob("*/metrics.json"))  # no job started its task
