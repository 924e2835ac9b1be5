"""trainer=ddp builds a DDP trainer (gloo on CPU); the SLURM launcher preset needs its plugin only when chosen."""

import importlib.util
from datetime import timedelta

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.plugins import Plugins
from hydra.utils import instantiate
from omegaconf import OmegaConf

from support import CONF


def _has_submitit() -> bool:
    try:
        return importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher") is not None
    except ModuleNotFoundError:  # no hydra_plugins namespace at all
        return False


HAS_SUBMITIT = _has_submitit()


def _compose(overrides=(), hydra=False):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=hydra)


def test_ddp_trainer_on_cpu_is_ddp_over_gloo(tmp_path):
    from lightning.pytorch.strategies import DDPStrategy

    cfg = _compose(["trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2", "trainer.sync_batchnorm=false"])
    trainer = instantiate(cfg.trainer, default_root_dir=str(tmp_path), logger=False)
    assert isinstance(trainer.strategy, DDPStrategy)
    assert trainer.num_devices == 2 and trainer.num_nodes == 1
    assert trainer.strategy._get_process_group_backend() == "gloo"
    assert trainer.strategy._timeout == timedelta(minutes=120)


def test_ddp_trainer_syncs_the_models_batch_norms_by_default():
    from torch import nn

    cfg = _compose(["trainer=ddp"])
    assert cfg.trainer.sync_batchnorm is True and cfg.trainer.accelerator == "gpu"
    net = instantiate(cfg.model)
    assert any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in net.modules())


@pytest.mark.skipif(HAS_SUBMITIT, reason="hydra-submitit-launcher is installed")
def test_the_slurm_preset_needs_its_plugin_only_when_chosen():
    cfg = _compose(hydra=True)
    assert "submitit" not in OmegaConf.to_yaml(cfg.hydra.launcher)
    with pytest.raises(Exception, match="submitit_slurm"):
        _compose(["hydra/launcher=slurm"], hydra=True)


@pytest.mark.skipif(not HAS_SUBMITIT, reason="needs the cluster extra: pip install -e '.[cluster]'")
def test_the_slurm_preset_builds_the_submitit_launcher():
    Plugins.instance()  # discovers the plugin, which registers hydra/launcher/submitit_slurm
    cfg = _compose(["hydra/launcher=slurm", "trainer=ddp", "trainer.num_nodes=2"], hydra=True)
    launcher = OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
    assert launcher["_target_"].endswith("SlurmLauncher")
    assert (launcher["nodes"], launcher["tasks_per_node"]) == (2, launcher["gpus_per_node"])
    assert instantiate(cfg.hydra.launcher).params["timeout_min"] == launcher["timeout_min"]
    assert _compose(["hydra/launcher=slurm"], hydra=True).hydra.launcher.nodes == 1  # trainer=cpu has no num_nodes


def test_every_process_waits_for_the_data_another_one_prepares(tmp_path, monkeypatch, caplog):
    """Under torchrun every process prepares the data before a process group exists, and jobs side by side share
    a data folder: a process that finds the folder locked waits for the lock, whichever rank it is (a job of its
    own logs that it waits), and then finds the data made."""
    import threading
    import time

    from mvsself.io import exclusive_lock
    from mvsself.tasks import launching

    from support import tiny_datamodule, tiny_generator

    for rank in (None, "1"):  # a job of its own (or rank 0), then another rank of a launch
        root = tmp_path / f"rank{rank}"  # not generated yet: the lock's holder would be generating it
        root.mkdir()
        monkeypatch.setattr(
            launching, "build_datamodule", lambda cfg, root=root: tiny_datamodule((root, tiny_generator()))
        )
        if rank is None:
            monkeypatch.delenv("RANK", raising=False)
        else:
            monkeypatch.setenv("RANK", rank)
        locked, release = threading.Event(), threading.Event()

        def generating_elsewhere(root=root, locked=locked, release=release):
            with exclusive_lock(root / ".synthetic.lock", "generating synthetic data"):
                locked.set()
                release.wait(30)

        holder = threading.Thread(target=generating_elsewhere)
        holder.start()
        assert locked.wait(10)
        try:
            threading.Timer(1.0, release.set).start()
            start = time.monotonic()
            with caplog.at_level("INFO", logger="mvsself.tasks.launching"):
                assert launching.prepare_data(None, {}).scenes("train")
            assert time.monotonic() - start >= 0.9
        finally:
            release.set()
            holder.join()
    assert caplog.text.count("waiting for it") == 1  # rank 0's line; the other ranks wait without one


@pytest.mark.parametrize(
    ("overrides", "env", "expected"),
    [
        (["trainer=cpu"], {"LOCAL_RANK": "0"}, "cpu"),
        (["trainer=gpu"], {}, "cuda:0"),
        (["trainer=ddp"], {"LOCAL_RANK": "3"}, "cuda:3"),  # devices: auto, one process per GPU
        (["trainer=ddp", "trainer.devices=[2,3]"], {"LOCAL_RANK": "1"}, "cuda:3"),
        (["trainer=ddp", "trainer.devices='0,2'"], {"LOCAL_RANK": "1"}, "cuda:2"),
        (["trainer=ddp"], {"SLURM_NTASKS": "8", "SLURM_LOCALID": "2"}, "cuda:2"),  # srun: no LOCAL_RANK
        (["trainer=gpu"], {"SLURM_NTASKS": "1", "SLURM_LOCALID": "2"}, "cuda:0"),  # an interactive allocation
    ],
)
def test_evaluation_runs_on_this_processs_gpu_when_the_trainer_trains_on_gpus(monkeypatch, overrides, env, expected):
    import torch

    from mvsself.tasks.launching import evaluation_device

    for name in ("LOCAL_RANK", "SLURM_NTASKS", "SLURM_LOCALID"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 4)
    assert evaluation_device(_compose(overrides)) == torch.device(expected)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert evaluation_device(_compose(overrides)) == torch.device("cpu")


def test_a_task_without_a_launch_of_several_processes_joins_no_group(monkeypatch):
    import torch

    from mvsself import dist

    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert not dist.join_launch_group(torch.device("cpu"))
    monkeypatch.setenv("WORLD_SIZE", "1")
    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    assert not dist.join_launch_group(torch.device("cpu")) and not torch.distributed.is_initialized()
