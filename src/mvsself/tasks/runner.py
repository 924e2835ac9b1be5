"""Dispatch a task by name inside its run folder, and always leave ``metrics.json`` behind.

Importing this module imports neither torch nor Lightning, so that the command line's ``--help`` and ``--cfg``
answer at once: a task's module, and the libraries it needs with it, is imported when :func:`run_task` runs it,
after the task's cheap checks (:mod:`mvsself.tasks.preflight`), so that a bad input answers at once too.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import logging
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig, OmegaConf, open_dict

from mvsself.tasks.preflight import preflight

log = logging.getLogger(__name__)

Task = Callable[[DictConfig, Path, dict], None]

# every task's function as "module:function", imported when the task runs
TASKS: dict[str, str] = {
    "generate": "mvsself.tasks.generate:generate",
    "train_unsup": "mvsself.tasks.train:train_unsup",
    "train_sup": "mvsself.tasks.self_train:train_sup",
    "self_train": "mvsself.tasks.self_train:self_train",
    "pseudo": "mvsself.tasks.self_train:pseudo",
    "eval": "mvsself.tasks.evaluate:evaluate",
    "summary": "mvsself.tasks.summary:summary",
    "pipeline": "mvsself.tasks.pipeline:pipeline",
    "control": "mvsself.tasks.control:control",
    "sfm": "mvsself.tasks.photos:sfm",
    "import_colmap": "mvsself.tasks.photos:import_colmap",
}


def task_function(name: str) -> Task:
    """The function of the task ``name`` (its module imported now); a ``ValueError`` for an unknown name."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; expected one of {sorted(TASKS)}")
    module, function = TASKS[name].split(":")
    return getattr(importlib.import_module(module), function)


def write_metrics(run_dir: Path, metrics: dict) -> Path:
    """``metrics.json``: one flat object of final values (non-finite numbers become null)."""
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in sorted(metrics.items())}
    path = run_dir / "metrics.json"
    with _atomic().atomic_write(path, "w") as f:
        json.dump(clean, f, indent=2)
    return path


def _atomic():
    """:mod:`mvsself.io.atomic` (the atomic writes and the run folder's lock; the standard library only), loaded
    from its file without the rest of the io package, whose readers bring torch: a refused run records its error
    at once. Registered under its own name, so the io package takes this same module when it is imported."""
    name = "mvsself.io.atomic"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[1] / "io" / "atomic.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def record_refusal(cfg: DictConfig, run_dir: Path, error: BaseException, seconds: float) -> None:
    """What a run refused by its preflight leaves, as every run does: ``config.yaml`` and ``metrics.json`` with
    the error, under the folder's lock. A folder that another process holds or that cannot be written is named
    instead (:func:`~mvsself.io.exclusive_lock`'s errors, as for a run that starts)."""
    atomic = _atomic()
    with atomic.exclusive_lock(run_dir / ".mvsself.lock", f"writing to {run_dir}"):
        with atomic.atomic_write(run_dir / "config.yaml", "w") as f:
            f.write(OmegaConf.to_yaml(cfg, resolve=True))
        write_metrics(run_dir, {"error": f"{type(error).__name__}: {error}", f"time/{cfg.task}_s": seconds})


def run_task(cfg: DictConfig, run_dir: str | Path | None = None) -> dict:
    """Run ``cfg.task`` in ``run_dir`` (default: Hydra's output folder) and return its metrics.

    Tasks add their final values to a shared ``metrics`` dict as they go, so a task that
    fails part-way still leaves what it measured (and the composed config) in its folder.
    The task's cheap checks (:func:`~mvsself.tasks.preflight.preflight`) run first, before its module and the
    libraries it needs are imported: a refused run leaves its config and the error as well.
    """
    start = time.perf_counter()
    if cfg.task not in TASKS:
        raise ValueError(f"unknown task {cfg.task!r}; expected one of {sorted(TASKS)}")
    if run_dir is None:
        run_dir = Path(cfg.paths.output_dir)
    else:  # called from code (tests, notebooks): the folder replaces Hydra's
        run_dir = Path(run_dir)
        with open_dict(cfg):
            cfg.paths.output_dir = str(run_dir)
    try:
        preflight(cfg, run_dir)
    except Exception as error:
        record_refusal(cfg, run_dir, error, time.perf_counter() - start)
        raise
    task = task_function(cfg.task)
    from mvsself import dist
    from mvsself.io import exclusive_lock

    check_config(cfg)
    finished = False
    try:
        if dist.launched_as_rank_zero():
            with exclusive_lock(run_dir / ".mvsself.lock", f"writing to {run_dir}"):
                metrics = _run_locked(task, cfg, run_dir)
        else:
            # another rank of a multi-process run: rank 0 holds the folder's lock and writes config and metrics
            # (the tasks write checkpoints, pseudo labels and reports from rank 0; each rank evaluates its share)
            _seed_everything(cfg.seed)
            metrics = {}
            task(cfg, run_dir, metrics)
        finished = True
        return metrics
    finally:
        dist.close_process_group(all_ranks_here=finished)


def check_config(cfg: DictConfig) -> None:
    """The choices a task reads late (self-training starts after the initialisation), checked before any work."""
    from mvsself.callbacks.pseudo_label import WEIGHTS
    from mvsself.losses.pseudo import KINDS as PSEUDO_LOSSES
    from mvsself.tasks.devices import check_training_devices

    if cfg.task not in TASKS:
        raise ValueError(f"unknown task {cfg.task!r}; expected one of {sorted(TASKS)}")
    pseudo = cfg.get("pseudo") or {}
    for key, allowed in (("weights", WEIGHTS), ("loss", PSEUDO_LOSSES)):
        if key in pseudo and pseudo[key] not in allowed:
            raise ValueError(f"pseudo.{key} must be one of {allowed}, got {pseudo[key]!r}")
    check_training_devices(cfg)  # trainer.precision, model.conv_autocast


def objective(cfg: DictConfig, metrics: dict) -> float | None:
    """The value an optimising sweeper (``sweep=optuna``) minimises or maximises: the metric named by
    ``optimized_metric`` (null: none). A job without a finite one (it failed, or the name is another task's)
    returns None, which the Optuna sweeper records as a failed trial and goes on."""
    name = cfg.get("optimized_metric")
    if not name:
        return None
    value = metrics.get(name)
    if not isinstance(value, int | float) or not math.isfinite(value):
        log.warning("optimized_metric %r is %r in this job's metrics; the trial counts as failed", name, value)
        return None
    return float(value)


def _seed_everything(seed: int) -> None:
    """Python's, NumPy's and torch's generators seeded, and the loading workers' from them (Lightning's)."""
    import lightning as L

    L.seed_everything(seed, workers=True, verbose=False)


def _run_locked(task: Task, cfg: DictConfig, run_dir: Path) -> dict:
    from mvsself.io import atomic_write

    with atomic_write(run_dir / "config.yaml", "w") as f:
        f.write(OmegaConf.to_yaml(cfg, resolve=True))
    _seed_everything(cfg.seed)
    metrics: dict = {}
    start = time.perf_counter()
    try:
        task(cfg, run_dir, metrics)
    except BaseException as error:
        metrics["error"] = f"{type(error).__name__}: {error}"
        raise
    finally:
        metrics[f"time/{cfg.task}_s"] = time.perf_counter() - start
        path = write_metrics(run_dir, metrics)
        log.info("metrics written to %s", path)
    return metrics
