"""task=control: the paper's claim as one experiment, against the control that decides it.

From one unsupervised initialisation, the same number of training steps ``N`` three ways, each with a fresh
optimiser at the self-training learning rate:

* ``unsup``: ``N`` more steps of the unsupervised loss (more of the same);
* ``labels``: one pseudo-label round from the initialisation, then ``N`` steps on its labels (the method);
* ``truth``: ``N`` steps of the same loss on the ground-truth depths (the upper bound).

Every model (the initialisation too) is scored on the held-out views and on every test scan. The gap the
labels close is ``(unsup - labels) / (unsup - truth)`` of each error (1: as good as the truth; 0: no better
than more unsupervised steps; negative: worse), in ``gap_closed/<metric>``. Metrics are prefixed by the
arm (``init/``, ``unsup/``, ``labels/``, ``truth/``); ``report.md`` tabulates the arms. A rerun into the
same folder keeps finished arms (with the times they took) and evaluations. ``ckpt=`` starts every arm from
that initialisation instead of training one.

``control.arms`` runs some of the arms only, and ``control.compare_with`` takes the others' scores from a
finished control run of the same initialisation (the same file's bytes), seed and ``steps``: label
strategies (``pseudo/labels``) are compared against one unsupervised and one ground-truth arm so, each
strategy a job of a multirun (experiment=control_cpu's header).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from pathlib import Path

import lightning as L
from omegaconf import DictConfig, OmegaConf, open_dict

from mvsself import dist
from mvsself.eval.report import write_pipeline_report
from mvsself.io import atomic_write
from mvsself.losses.pseudo import SPREAD_KINDS
from mvsself.models.checkpoint import weights_path
from mvsself.tasks.building import build_system, build_trainer
from mvsself.tasks.inputs import check_inputs
from mvsself.tasks.launching import prepare_data, save_weights
from mvsself.tasks.pipeline import evaluate_stages
from mvsself.tasks.self_train import self_train_from
from mvsself.tasks.train import train_unsup_from

log = logging.getLogger(__name__)

ARMS = ("unsup", "labels", "truth")
# errors (lower is better) whose gap the labels close
GAP_METRICS = ("depth/abs_err", "test/depth/abs_err", "pcd/overall", "pcd/acc", "pcd/comp")


def control(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    checkpoints = run_dir / "checkpoints"
    steps = int(cfg.control.steps)
    init = Path(cfg.ckpt) if cfg.ckpt else weights_path(checkpoints / "unsup_final.pt")
    trained_here = not cfg.ckpt and not init.is_file()
    arms = _arms(cfg)
    check_inputs(cfg, [] if trained_here else [init], pseudo_labels=True, evaluation=True)
    compared = _compared_arms(cfg, init, arms) if cfg.control.get("compare_with") else {}
    start = time.perf_counter()
    if trained_here:
        train_unsup_from(cfg, run_dir, {}, None, evaluate=False)
    elif not cfg.ckpt:
        log.info("control: found the initialisation %s", init)
    metrics["time/init_s"] = time.perf_counter() - start

    models = {"init": init} if cfg.control.evaluate_init else {}
    times_path = checkpoints / "control_times.json"  # each arm's seconds when it was trained, kept for a rerun
    times = json.loads(times_path.read_text()) if times_path.is_file() else {}
    for arm in arms:
        start = time.perf_counter()
        models[arm], trained = _train_arm(cfg, run_dir, arm, init, steps, metrics)
        if trained:
            times[arm] = time.perf_counter() - start
            dist.on_rank_zero(lambda: _write_json(times_path, times))
        if arm in times:
            metrics[f"time/{arm}_s"] = times[arm]

    evaluate_stages(cfg, models, run_dir, metrics)
    metrics.update(compared)
    metrics.update(gap_closed(metrics))
    for key in GAP_METRICS:
        if f"gap_closed/{key}" in metrics:
            log.info("gap closed by the labels, %s: %.3f", key, metrics[f"gap_closed/{key}"])
    shown = [*models, *(arm for arm in ARMS if arm not in models and any(k.startswith(f"{arm}/") for k in compared))]
    dist.on_rank_zero(lambda: write_pipeline_report(run_dir, metrics, shown, 0, cfg.depth_thresholds))


def _arms(cfg: DictConfig) -> list[str]:
    arms = list(cfg.control.get("arms") or ARMS)
    unknown = [arm for arm in arms if arm not in ARMS]
    if unknown or len(set(arms)) != len(arms):
        raise ValueError(f"control.arms: each of {ARMS} at most once, got {arms}")
    return [arm for arm in ARMS if arm in arms]


def _compared_arms(cfg: DictConfig, init: Path, arms: list[str]) -> dict[str, float]:
    """The scores (``<arm>/...`` and ``time/<arm>_s``) of the arms not run here, from the finished control run
    ``control.compare_with``, after checking that it started from the same initialisation, seed and steps."""
    other = Path(cfg.control.compare_with)
    files = {name: other / name for name in ("metrics.json", "config.yaml")}
    for path in files.values():
        if not path.is_file():
            raise FileNotFoundError(f"control.compare_with: {path} is missing; is {other} a finished task=control run?")
    other_cfg = OmegaConf.load(files["config.yaml"])
    other_init = other_cfg.get("ckpt") or weights_path(other / "checkpoints" / "unsup_final.pt")
    other_init = Path(other_init)
    if not init.is_file() or not other_init.is_file() or _digest(init) != _digest(other_init):
        raise ValueError(
            f"control.compare_with: {other} started from {other_init}, not the same weights as this run's {init}"
        )
    # what the scores depend on besides the weights: the arms' length and order, and the test-time fusion
    # (a run from before eval.shift existed fused without it)
    for key, default in (("seed", None), ("control.steps", None), ("eval.consistency", None), ("eval.shift", False)):
        mine, theirs = (_plain(OmegaConf.select(c, key, default=default)) for c in (cfg, other_cfg))
        if theirs != mine:
            raise ValueError(f"control.compare_with: {files['config.yaml']} has {key}={theirs}, this run {mine}")
    taken = [arm for arm in ARMS if arm not in arms]
    scores = json.loads(files["metrics.json"].read_text())
    found = {k: v for k, v in scores.items() if any(k.startswith(f"{arm}/") or k == f"time/{arm}_s" for arm in taken)}
    missing = [arm for arm in taken if not any(k.startswith(f"{arm}/") for k in found)]
    if missing:
        raise ValueError(f"control.compare_with: {files['metrics.json']} has no scores of the arm(s) {missing}")
    log.info("control: arms %s from %s", taken, other)
    return found


def _plain(value):
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def gap_closed(metrics: dict) -> dict[str, float]:
    """``gap_closed/<key>`` = (unsup - labels) / (unsup - truth) for every error in ``GAP_METRICS`` (and per test
    scan's cloud) that all three arms have; NaN where the truth is no better than more unsupervised steps."""
    per_scan = {k.removeprefix("truth/") for k in metrics if k.startswith("truth/test/scan")}
    keys = set(GAP_METRICS) | {k for k in per_scan if k.endswith(GAP_METRICS)}
    out = {}
    for key in sorted(keys):
        values = [metrics.get(f"{arm}/{key}") for arm in ARMS]
        if any(not isinstance(v, int | float) or not math.isfinite(v) for v in values):
            continue
        unsup, labels, truth = values
        out[f"gap_closed/{key}"] = (unsup - labels) / (unsup - truth) if unsup > truth else float("nan")
    return out


def _train_arm(cfg: DictConfig, run_dir: Path, arm: str, init: Path, steps: int, metrics: dict) -> tuple[Path, bool]:
    """The arm's weights, trained for ``steps`` from the weights in ``init`` unless a finished file is there, and
    whether they were trained now."""
    path = weights_path(run_dir / "checkpoints" / ("iter1.pt" if arm == "labels" else f"control_{arm}.pt"))
    round_metrics = run_dir / "pseudo" / "control_labels.json"  # the round's measures, kept for a rerun
    if path.is_file():
        log.info("control, %s: found %s, not retraining", arm, path)
        if arm == "labels" and round_metrics.is_file():
            metrics.update(json.loads(round_metrics.read_text()))
        return path, False
    lr = cfg.pseudo.lr
    L.seed_everything(cfg.seed, workers=True, verbose=False)  # every arm sees the same order of samples
    if arm == "labels":
        arm_cfg = cfg.copy()
        with open_dict(arm_cfg):
            arm_cfg.pseudo.rounds = 1
            arm_cfg.pseudo.batches_per_epoch = steps
        trained: dict = {}
        self_train_from(arm_cfg, run_dir, trained, init, evaluate=False)
        measured = {k.replace("pseudo/iter1/", "labels/pseudo/"): v for k, v in trained.items() if "/" in k}
        metrics.update(measured)
        dist.on_rank_zero(lambda: _write_json(round_metrics, measured))
        return path, True
    arm_cfg = cfg.copy()
    with open_dict(arm_cfg):
        if arm == "truth":
            arm_cfg.data.depth_source.train = "gt"
            if arm_cfg.pseudo.loss in SPREAD_KINDS:  # the truth has no spread: the paper's L1 on it
                arm_cfg.pseudo.loss = "l1"
    datamodule = prepare_data(arm_cfg, {})
    system = "unsupervised" if arm == "unsup" else "pseudo_supervised"
    module = build_system(arm_cfg, system, ckpt=init, **({"optimizer": {"lr": lr}} if lr is not None else {}))
    trainer = build_trainer(
        arm_cfg, stage=f"control_{arm}", max_steps=steps, max_epochs=-1, limit_val_batches=0, num_sanity_val_steps=0
    )
    trainer.fit(module, datamodule=datamodule)
    save_weights(module.net, path, f"control_{arm}")
    return path, True


def _write_json(path: Path, values: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "w") as f:
        json.dump(values, f, indent=2, default=float)
