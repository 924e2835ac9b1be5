"""task=pipeline (the default): the whole self-supervised method, end to end.

data (generated if missing) -> unsupervised initialisation -> T outer iterations of pseudo labels
and self-training -> evaluation of every stage's model. Metrics are prefixed by the stage
(``init/...``, ``iter<k>/...``); ``report.md`` tabulates them as the paper's iteration table.
Rerunning into the same folder (``hydra.run.dir=...``) resumes: a finished initialisation is
kept, self-training continues from its last checkpoint and pseudo-label rounds from their manifests.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from omegaconf import DictConfig, open_dict

from mvsself import dist
from mvsself.eval.report import write_pipeline_report
from mvsself.models import load_weights
from mvsself.tasks.evaluate import evaluate_model
from mvsself.tasks.self_train import self_train
from mvsself.tasks.stages import prepare_data
from mvsself.tasks.train import build_net, train_unsup

log = logging.getLogger(__name__)


def pipeline(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    checkpoints = run_dir / "checkpoints"
    init_ckpt = checkpoints / "unsup_final.ckpt"
    start = time.perf_counter()
    if init_ckpt.is_file():
        log.info("unsupervised initialisation: found %s, not retraining", init_ckpt)
    else:
        init: dict = {}
        train_unsup(cfg, run_dir, init, evaluate_after=False)
        metrics.update({k if k.startswith(("data/", "time/")) else f"init/{k}": v for k, v in init.items()})
    metrics["time/init_s"] = time.perf_counter() - start

    start = time.perf_counter()
    self_cfg = cfg.copy()
    with open_dict(self_cfg):
        self_cfg.ckpt = str(init_ckpt)
    trained: dict = {}
    self_train(self_cfg, run_dir, trained, evaluate_after=False)
    metrics.update({k: v for k, v in trained.items() if k.startswith(("pseudo/", "time/"))})
    metrics["time/self_train_s"] = time.perf_counter() - start

    start = time.perf_counter()
    datamodule = prepare_data(cfg, {})
    stages = {"init": init_ckpt} | {f"iter{k}": checkpoints / f"iter{k}.ckpt" for k in range(1, cfg.pseudo.rounds + 1)}
    gt_cache: dict = {}
    for name, path in stages.items():
        net = build_net(cfg)
        load_weights(net, path)
        result = evaluate_model(cfg, net, datamodule, run_dir / "eval" / name, name, gt_cache)
        metrics.update({f"{name}/{k}": v for k, v in result.items()})
    metrics["time/eval_s"] = time.perf_counter() - start

    def report() -> None:
        path = write_pipeline_report(run_dir, metrics, list(stages), cfg.pseudo.rounds, cfg.depth_thresholds)
        log.info("report: %s\n%s", path, path.read_text())

    dist.on_rank_zero(report)
