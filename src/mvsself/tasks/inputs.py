"""What a task names, checked before it generates data, trains or writes anything: the checkpoints it starts
from or scores (loadable, and weights of the configured network), its data (root, layout, scans) and the config
values it reads late. Each check raises the error the work would raise later, naming the file, key or value
(a missing or malformed file: ``FileNotFoundError`` or :class:`~mvsself.io.MVSFormatError`, which the command
line reports without a traceback, exit code 2).

The cheap checks ran before, when the task was started (:mod:`mvsself.tasks.preflight`: named files that do not
exist, data folders, config values); these are the thorough ones, that need the training code."""

from __future__ import annotations

import logging
from collections.abc import Iterable
from pathlib import Path

import hydra
import torch
from hydra.errors import InstantiationException
from omegaconf import DictConfig

from mvsself.data import MVSDataModule, SyntheticDataModule
from mvsself.data.datamodules import SPLITS
from mvsself.data.synthetic import SyntheticWriter
from mvsself.data.synthetic.textures import texture_photo_path
from mvsself.losses.pseudo import SPREAD_KINDS
from mvsself.models.checkpoint import checked_state_dict
from mvsself.recon.photo_check import PhotometricCheck
from mvsself.recon.shift import PhotometricShift
from mvsself.systems.pseudo_supervised import check_synthesis
from mvsself.tasks.building import build_datamodule, build_unseen_datamodule
from mvsself.tasks.preflight import check_test_shift
from mvsself.types import Scene

log = logging.getLogger(__name__)


def check_inputs(
    cfg: DictConfig,
    checkpoints: Iterable[str | Path | None] = (),
    pseudo_labels: bool = False,
    evaluation: bool = False,
) -> None:
    """The checks a task asks, cheapest first: the config values of the pseudo-label round (``pseudo_labels``)
    and of the evaluation (``evaluation``), every given checkpoint, the data."""
    if pseudo_labels:
        callback = hydra.utils.instantiate(cfg.pseudo.callback)  # the filter's, fusion's and surface's values
        check_label_loss(cfg, callback.labeler.labels.spread)
        check_synthesis_term(cfg)
    if evaluation:
        hydra.utils.instantiate(cfg.eval.consistency)
        check_test_shift(cfg)
        check_unseen_scene(cfg)
    for path in checkpoints:
        if path:
            check_checkpoint(cfg, path)
    datamodule = check_data(cfg)
    if pseudo_labels and datamodule is not None:
        check_label_images(callback.labeler.shift, "shift", datamodule.scenes("train"))
        check_label_images(callback.labeler.check, "check", datamodule.scenes("train"))


def check_unseen_scene(cfg: DictConfig) -> None:
    """``eval.unseen``'s scene can be generated: its generator's values and its photographs (read at the end of a
    pipeline, after the training)."""
    try:
        unseen = build_unseen_datamodule(cfg, None)
    except (ValueError, InstantiationException) as error:  # the generator's own checks, on eval.unseen's values
        raise ValueError(f"eval.unseen: {error.__cause__ or error}") from None  # the cause, not Hydra's wrapping
    for name in unseen.generator.texture_photos if unseen is not None else ():
        try:
            texture_photo_path(name)
        except FileNotFoundError as error:
            raise FileNotFoundError(f"eval.unseen.texture_photos: {error}") from None


def check_label_loss(cfg: DictConfig, labels_have_spread: bool) -> None:
    """The loss on the labels can be computed from them: the losses that weigh by a spread need labels that have one."""
    kind = cfg.pseudo.get("loss", "l1")
    if kind in SPREAD_KINDS and not labels_have_spread:
        raise ValueError(
            f"pseudo.loss={kind} weighs each label by its spread, and these labels have none "
            f"({cfg.pseudo.labels._target_}): choose pseudo/labels=soft or set pseudo.labels.spread=true"
        )
    if labels_have_spread and kind not in SPREAD_KINDS:
        log.warning("the labels have a spread that pseudo.loss=%s does not use (those that do: %s)", kind, SPREAD_KINDS)


def check_synthesis_term(cfg: DictConfig) -> None:
    """The self-training's synthesis term (``pseudo.synthesis``) has values its module takes, before the
    initialisation trains for minutes."""
    node = cfg.system.pseudo_supervised
    try:
        check_synthesis(node.synthesis_weight, node.synthesis_where, node.synthesis_unit)
    except ValueError as error:
        raise ValueError(f"pseudo.synthesis: {error}") from None


def check_checkpoint(cfg: DictConfig, path: str | Path) -> None:
    """The file ``path`` holds weights that load into the configured network ``cfg.model``
    (:func:`~mvsself.models.checkpoint.checked_state_dict`). The network is built on the meta device, without
    memory or initialisation, and with the random generators left as they were (a run draws the same numbers
    with or without this check)."""
    with torch.random.fork_rng(devices=[]), torch.device("meta"):
        net = hydra.utils.instantiate(cfg.model)
    checked_state_dict(net, path)


def check_data(cfg: DictConfig) -> MVSDataModule | None:
    """The configured data: its module's arguments, and every split's scenes parsed (root, layout, scan names,
    each view's files); the data module, or None for the built-in synthetic data when it is not generated yet
    (the task generates it, in a layout that needs no check)."""
    datamodule = build_datamodule(cfg)
    if isinstance(datamodule, SyntheticDataModule):
        if not SyntheticWriter(datamodule.root, datamodule.generator, progress=False).is_complete():
            return None
    for split in SPLITS:
        datamodule.scenes(split)
    return datamodule


def check_label_images(part: PhotometricShift | PhotometricCheck | None, name: str, scenes: list[Scene]) -> None:
    """Every training view has an image of the set the labels' shift or check (``pseudo.<name>``) matches on: a
    round would otherwise stop at its labels, after the initialisation and the round's inference."""
    if part is None or part.image_set != "hr":  # every view has its training images
        return
    for scene in scenes:
        for v, view in sorted(scene.views.items()):
            if not view.hr_images:
                raise FileNotFoundError(
                    f"pseudo.{name}.image_set='hr': {scene.name} view {v} has no high-resolution image (this data "
                    f"has none): set pseudo.{name}.image_set=train, or pseudo/{name}=none"
                )
