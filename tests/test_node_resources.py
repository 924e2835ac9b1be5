"""How many cores a rank of a node may use (dist.cpus_per_rank), and the GPU preset's bounded surface stage."""

import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from mvsself.dist import cpus_per_rank, local_world_size

from support import CONF


@pytest.mark.parametrize(
    ("environ", "ranks"),
    [
        ({}, 1),  # one plain process
        ({"LOCAL_WORLD_SIZE": "8", "WORLD_SIZE": "16", "LOCAL_RANK": "3"}, 8),  # torchrun, 2 nodes of 8
        ({"SLURM_NTASKS": "8", "SLURM_NTASKS_PER_NODE": "4"}, 4),  # srun
        ({"SLURM_NTASKS": "8", "SLURM_TASKS_PER_NODE": "4(x2)"}, 4),
        ({"SLURM_NTASKS": "1", "SLURM_TASKS_PER_NODE": "1"}, 1),  # an interactive allocation
        ({"LOCAL_RANK": "1", "WORLD_SIZE": "2"}, 2),  # Lightning's own processes (trainer=ddp, one node)
    ],
)
def test_local_world_size_is_read_from_the_launcher(environ, ranks):
    assert local_world_size(environ) == ranks


def test_cpus_per_rank_share_the_affinity_among_the_nodes_ranks():
    assert cpus_per_rank({}, affinity=16) == 16
    assert cpus_per_rank({"LOCAL_WORLD_SIZE": "8"}, affinity=64) == 8
    assert cpus_per_rank({"LOCAL_WORLD_SIZE": "8"}, affinity=4) == 1  # at least one
    # srun binds a task to its own cores: the affinity is the task's already, not divided again
    assert cpus_per_rank({"SLURM_NTASKS": "4", "SLURM_NTASKS_PER_NODE": "4", "SLURM_CPUS_PER_TASK": "6"}, 6) == 6
    assert cpus_per_rank({"SLURM_NTASKS": "4", "SLURM_NTASKS_PER_NODE": "4", "SLURM_CPUS_PER_TASK": "6"}, 32) == 6
    assert cpus_per_rank() >= 1  # this process


def test_the_gpu_preset_fuses_per_voxel_and_surfaces_with_its_ranks_share_of_cores(monkeypatch):
    from mvsself import dist

    with initialize_config_dir(str(CONF), version_base="1.3"):
        labeler = compose("config", ["pseudo=gpu"]).pseudo.callback.labeler
    assert labeler.fusion.voxel_size == 0.2  # DTU's evaluation density, mm
    surface = instantiate(labeler.surface)
    assert surface.depth == 11 and surface.n_threads == "per_rank"
    monkeypatch.setattr(dist.os, "sched_getaffinity", lambda pid: set(range(32)))
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "8")
    assert surface.threads() == 4
