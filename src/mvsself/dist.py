"""Work shared by the processes of a distributed run; every helper is a no-op in one process.

A launcher creates the process group (Lightning's DDP strategy, or a caller's
``torch.distributed.init_process_group``); a task that trains nothing, and so has no strategy,
joins a torchrun launch's group with :func:`join_launch_group`; :func:`close_process_group` ends
it. Without one, or with one of a single process, ``rank() == 0``, ``world_size() == 1``,
``shard(items) == list(items)``, ``gather(fn) == [fn()]`` and ``on_rank_zero(fn) == fn()``, and
no ``torch.distributed`` call is made beyond asking whether a group exists.

A step that all ranks take together must not leave the others waiting when one fails: ``gather``
and ``on_rank_zero`` carry a failure to every rank, which raises too (the failing rank its own
exception, the others :class:`RankFailed` naming it) instead of hanging at the next collective.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from datetime import timedelta
from typing import TypeVar

import torch
import torch.distributed as td
from torch import nn

T = TypeVar("T")


# as conf/trainer/ddp.yaml's: a pseudo-label round or an evaluation waits for the rank with the largest scenes
COLLECTIVE_TIMEOUT = timedelta(minutes=120)


class RankFailed(RuntimeError):
    """Another rank failed in a step that all ranks take together."""


def is_distributed() -> bool:
    """Whether a process group of more than one process exists."""
    return td.is_available() and td.is_initialized() and td.get_world_size() > 1


def rank() -> int:
    return td.get_rank() if is_distributed() else 0


def world_size() -> int:
    return td.get_world_size() if is_distributed() else 1


def launched_as_rank_zero(environ: Mapping[str, str] | None = None) -> bool:
    """Whether the launcher made this process global rank 0, read from the environment before any group exists.

    For what one process of a run must do alone before training starts (the run folder's lock,
    its config.yaml and metrics.json). torchrun sets ``RANK``; Lightning's own child processes
    ``LOCAL_RANK`` and ``NODE_RANK``; ``srun`` ``SLURM_PROCID`` (read only in a job of several
    tasks: an interactive allocation of one task has it too). A plain process is rank 0.
    """
    env = os.environ if environ is None else environ
    if "RANK" in env:
        return int(env["RANK"]) == 0
    if int(env.get("SLURM_NTASKS", "1")) > 1 and "SLURM_PROCID" in env:
        return int(env["SLURM_PROCID"]) == 0
    if "LOCAL_RANK" in env:
        return int(env["LOCAL_RANK"]) == 0 and int(env.get("NODE_RANK", env.get("GROUP_RANK", "0"))) == 0
    return True


def local_world_size(environ: Mapping[str, str] | None = None) -> int:
    """How many processes of this launch share this node, from the launcher's environment: torchrun's
    ``LOCAL_WORLD_SIZE``; srun's ``SLURM_NTASKS_PER_NODE`` (or the first count of ``SLURM_TASKS_PER_NODE``,
    ``"4(x2)"`` -> 4) in a job of several tasks; Lightning's own processes (``LOCAL_RANK`` and ``WORLD_SIZE``,
    one node: ``trainer=ddp``) ``WORLD_SIZE`` (on several nodes this undercounts each rank's cores); else 1."""
    env = os.environ if environ is None else environ
    if "LOCAL_WORLD_SIZE" in env:
        return max(1, int(env["LOCAL_WORLD_SIZE"]))
    if int(env.get("SLURM_NTASKS", "1")) > 1:
        per_node = env.get("SLURM_NTASKS_PER_NODE") or env.get("SLURM_TASKS_PER_NODE", "1")
        return max(1, int(per_node.split("(")[0].split(",")[0]))
    if "LOCAL_RANK" in env and "WORLD_SIZE" in env:
        return max(1, int(env["WORLD_SIZE"]))
    return 1


def cpus_per_rank(environ: Mapping[str, str] | None = None, affinity: int | None = None) -> int:
    """CPU cores this process may use without crowding the other ranks of its node: the cores it may run on
    (``os.sched_getaffinity``, or ``affinity``) divided by :func:`local_world_size`, at least 1. Under srun
    with ``SLURM_CPUS_PER_TASK`` the affinity is usually the task's own already: then at most that many."""
    env = os.environ if environ is None else environ
    cores = affinity if affinity is not None else len(os.sched_getaffinity(0))
    if "SLURM_CPUS_PER_TASK" in env and int(env.get("SLURM_NTASKS", "1")) > 1:
        return max(1, min(cores, int(env["SLURM_CPUS_PER_TASK"])))
    return max(1, cores // local_world_size(env))


def join_launch_group(device: torch.device, timeout: timedelta = COLLECTIVE_TIMEOUT) -> bool:
    """Join the group of a torchrun launch of several processes (``env://``), for a task without a
    Lightning strategy (``task=eval``); False where there is none to join or a group exists already.
    ``timeout``: how long a collective waits for the slowest rank (torch's default is 10 minutes)."""
    if td.is_initialized() or int(os.environ.get("WORLD_SIZE", "1")) <= 1 or "MASTER_ADDR" not in os.environ:
        return False
    if device.type == "cuda":
        torch.cuda.set_device(device)
    td.init_process_group("nccl" if device.type == "cuda" else "gloo", timeout=timeout)
    return True


def shard(items: Sequence[T], part: int | None = None, parts: int | None = None) -> list[T]:
    """This rank's share of ``items`` (or share ``part`` of ``parts``): a contiguous block; sizes differ by <= 1.

    Contiguous (not strided) so that a rank's views mostly come from the same scenes, whose
    neighbouring maps it then reads once.
    """
    r = rank() if part is None else part
    n = world_size() if parts is None else parts
    if not 0 <= r < n:
        raise ValueError(f"rank {r} outside a world of {n}")
    size, extra = divmod(len(items), n)
    start = r * size + min(r, extra)
    return list(items[start : start + size + (r < extra)])


def barrier() -> None:
    """Wait until every rank is here."""
    if is_distributed():
        td.barrier(**_device_ids())


def close_process_group(all_ranks_here: bool = True) -> None:
    """Destroy the process group (a launcher's or Lightning's, which Lightning leaves alive) before exit.

    Left to interpreter finalisation, gloo's worker threads can still hold work whose tensors
    need the GIL, and the process aborts ("terminate called without an active exception",
    SIGABRT) after it has done everything right. ``all_ranks_here``: every rank ends together,
    so wait for the others first; after a failure the others may never come, so do not.
    """
    if not (td.is_available() and td.is_initialized()):
        return
    if all_ranks_here:
        barrier()
    td.destroy_process_group()


def gather(fn: Callable[[], T]) -> list[T]:
    """``fn()`` on every rank; every rank gets all the results, in rank order (a barrier too)."""
    if not is_distributed():
        return [fn()]
    error, outcome = None, None
    try:
        outcome = (None, fn())
    except Exception as e:
        error, outcome = e, (f"{type(e).__name__}: {e}", None)
    everyone: list = [None] * td.get_world_size()
    td.all_gather_object(everyone, outcome)
    _raise_failures([failure for failure, _ in everyone], error)
    return [value for _, value in everyone]


def on_rank_zero(fn: Callable[[], T]) -> T:
    """``fn()`` on rank 0 only; every rank returns its result once rank 0 has it (the others wait)."""
    if not is_distributed():
        return fn()
    error, box = None, [None]
    if td.get_rank() == 0:
        try:
            box = [(None, fn())]
        except Exception as e:
            error, box = e, [(f"{type(e).__name__}: {e}", None)]
    td.broadcast_object_list(box, src=0)
    failure, value = box[0]
    _raise_failures([failure], error)
    return value


def broadcast_module(module: nn.Module) -> None:
    """Copy rank 0's parameters and buffers into ``module`` on every rank, in place.

    DDP keeps parameters equal but each rank updates its own batch-norm statistics (without
    ``sync_batchnorm``), so ranks that infer pseudo labels would otherwise use slightly
    different networks; DDP itself broadcasts rank 0's buffers at the next forward anyway.
    """
    if not is_distributed():
        return
    with torch.no_grad():
        for tensor in module.state_dict().values():
            if tensor.is_contiguous():
                td.broadcast(tensor, src=0)
            else:
                dense = tensor.contiguous()
                td.broadcast(dense, src=0)
                tensor.copy_(dense)


def _raise_failures(failures: list[str | None], own: Exception | None) -> None:
    if own is not None:
        raise own
    named = [f"rank {r}: {failure}" for r, failure in enumerate(failures) if failure is not None]
    if named:
        raise RankFailed("; ".join(named))


def _device_ids() -> dict:
    if td.get_backend() == "nccl":
        return {"device_ids": [torch.cuda.current_device()]}
    return {}
