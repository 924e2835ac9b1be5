"""The checks of a task's inputs that need no training code, run before anything heavy is imported.

:func:`~mvsself.tasks.runner.run_task` calls :func:`preflight` first, so that a bad input answers in about a
second, not after the seconds that importing torch and Lightning take: a named file that does not exist (the
checkpoint, a summary's or a control's folder, the VGG weights), a data root that is missing or not of its layout,
and a config value that its parameter object refuses (each node of :data:`~mvsself.conf.schema.PARAMS_OF_TARGET`,
built as its :mod:`mvsself.params` class: ranges, units, combinations). The thorough checks follow once the task's
module is imported (:mod:`mvsself.tasks.inputs`: a checkpoint's weights, every file of the data's scenes).

Imports neither torch, Lightning nor Open3D (``tests/test_preflight.py``). A missing file raises
``FileNotFoundError``, a bad value :class:`InputError` (a ``ValueError``), each naming the file or key; the command
line reports both without a traceback (exit code 2).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Iterator
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from mvsself.conf.schema import PARAMS_OF_TARGET
from mvsself.params import LENGTH_UNITS

# what each task reads of the config: the data (and ``ckpt`` when given), the pseudo-label round, the evaluation
# (as its check_inputs call in tasks/ asks); a task not named here gets the checks of its config values only
READS = {
    "generate": ("data",),
    "train_unsup": ("data", "ckpt"),
    "train_sup": ("data", "ckpt"),
    "self_train": ("data", "ckpt", "pseudo"),
    "pseudo": ("data", "ckpt", "pseudo"),
    "eval": ("data", "ckpt", "eval"),
    "pipeline": ("data", "ckpt", "pseudo", "eval"),
    "control": ("data", "ckpt", "pseudo", "eval"),
}
# the tasks that cannot run without ``ckpt``, and what they say
NEEDS_CKPT = {
    "eval": "task=eval evaluates a checkpoint: give ckpt=PATH (a Lightning or weights file)",
    "pseudo": "task=pseudo makes labels with a trained network: give ckpt=PATH",
}
# the tasks that train with the unsupervised loss (its perceptual term reads loss.vgg_weights)
UNSUPERVISED_TRAINING = ("train_unsup", "pipeline", "control")
# the data modules that read a folder that must exist, and its layout (docs/method.md, "Data"); the built-in
# synthetic data is generated into its root, and a module not named here is checked by its own code
FOLDER_DATA = {
    "mvsself.data.DTUDataModule": "the DTU training layout",
    "mvsself.data.FolderDataModule": "the test layout",
    "mvsself.data.TanksDataModule": "the test layout",
}
TEST_LAYOUT = "{scene}/cams/, {scene}/images/, {scene}/pair.txt"
# the tasks whose own checks import no training code ("module:function"): run here, before anything heavy
OWN_CHECKS = {"sfm": "mvsself.tasks.photos:check_sfm", "import_colmap": "mvsself.tasks.photos:check_import"}


class InputError(ValueError):
    """A config value, folder or file that a task cannot run with; the message names the key or the path."""


def preflight(cfg: DictConfig, run_dir: str | Path | None = None) -> None:
    """Every cheap check of ``cfg.task``'s inputs, values first, then files, then the data's folders.
    ``run_dir``: the run's folder (a rerun of ``task=pipeline`` there keeps its initialisation and reads no
    ``ckpt``)."""
    reads = READS.get(cfg.task, ())
    check_values(cfg, reads)
    check_files(cfg, reads, None if run_dir is None else Path(run_dir))
    if "data" in reads and cfg.task != "generate":
        check_data_folders(cfg)
    if cfg.task in OWN_CHECKS:
        module, function = OWN_CHECKS[cfg.task].split(":")
        getattr(importlib.import_module(module), function)(cfg)


def check_values(cfg: DictConfig, reads: tuple[str, ...]) -> None:
    """The parameter nodes of the parts the task reads, each built as its parameter class; the depth
    thresholds; the test-time shift's switch; the supervised task's labels."""
    for part in reads:
        if part != "ckpt" and part in cfg:
            for path, node in parameter_nodes(cfg[part], part):
                if path != "eval.shift_search":  # read only with eval.shift on: check_test_shift
                    check_node(path, node)
    if "data" in reads:
        check_depth_thresholds(cfg)
    if "eval" in reads:
        check_test_shift(cfg)
    if cfg.task == "train_sup" and OmegaConf.select(cfg, "data.depth_source.train") != "gt":
        raise InputError("task=train_sup trains on ground truth: set data.depth_source.train=gt")


def parameter_nodes(node, path: str) -> Iterator[tuple[str, DictConfig]]:
    """Every node under ``node`` (at ``path``) whose ``_target_`` has a parameter class, depth first; an
    interpolation (``${pseudo.consistency}``) is not followed: the node it names is visited where it is."""
    if not isinstance(node, DictConfig):
        return
    if node.get("_target_") in PARAMS_OF_TARGET:
        yield path, node
    for key in node:
        if isinstance(key, str) and not key.startswith("_") and not OmegaConf.is_interpolation(node, key):
            yield from parameter_nodes(node[key], f"{path}.{key}")


def check_node(path: str, node: DictConfig) -> None:
    """``node`` built as the parameter class of its ``_target_`` (its checks run: ranges, units, combinations)."""
    values = OmegaConf.to_container(node, resolve=True)
    params = PARAMS_OF_TARGET[values["_target_"]]
    try:
        params(**{k: v for k, v in values.items() if not k.startswith("_")})
    except (TypeError, ValueError) as error:
        raise InputError(f"{path}: {error}") from None


def check_depth_thresholds(cfg: DictConfig) -> None:
    """``depth_thresholds`` are positive numbers in a unit of :data:`~mvsself.params.LENGTH_UNITS`."""
    unit = cfg.get("depth_thresholds_unit", "scene")
    if unit not in LENGTH_UNITS:
        raise InputError(f"depth_thresholds_unit must be one of {LENGTH_UNITS}, got {unit!r}")
    for t in cfg.get("depth_thresholds") or []:
        if isinstance(t, bool) or not isinstance(t, int | float) or not (math.isfinite(t) and t > 0):
            raise InputError(f"depth_thresholds must be positive numbers, got {list(cfg.depth_thresholds)}")


def check_test_shift(cfg: DictConfig) -> None:
    """``eval.shift`` is a boolean and, when on, ``eval.shift_search`` has values the search takes: an evaluation
    would otherwise stop at the first test scan, after the training and the held-out views."""
    shift = cfg.eval.get("shift", False)
    if not isinstance(shift, bool):
        raise InputError(f"eval.shift must be true or false, got {shift!r}")
    if shift:
        check_node("eval.shift_search", cfg.eval.shift_search)
        if cfg.eval.shift_search.get("image_set", "hr") != "hr":  # the schema's field, of the labels' shift
            raise InputError(
                f"eval.shift_search.image_set={cfg.eval.shift_search.image_set!r} is not used: the test views' own "
                "images are matched (eval.image_size sets their size)"
            )


def check_files(cfg: DictConfig, reads: tuple[str, ...], run_dir: Path | None) -> None:
    """The files and folders the task names exist: ``ckpt``, ``summary.dir``, ``control.compare_with``, and
    ``loss.vgg_weights`` where the perceptual term is on."""
    kept = cfg.task == "pipeline" and _kept_initialisation(run_dir)  # a rerun: no ckpt read, no initialisation
    if "ckpt" in reads:
        if not cfg.get("ckpt") and cfg.task in NEEDS_CKPT:
            raise InputError(NEEDS_CKPT[cfg.task])
        if cfg.get("ckpt") and not kept:
            path = Path(cfg.ckpt)
            if not path.is_file():
                what = "a folder, not a file" if path.is_dir() else "no such file"
                raise FileNotFoundError(f"checkpoint {path}: {what}")
    if cfg.task == "summary":
        folder = OmegaConf.select(cfg, "summary.dir")
        if not folder:
            raise InputError("task=summary reads a multirun folder: give summary.dir=outputs/multirun/<task>/<time>")
        if not Path(folder).is_dir():
            raise FileNotFoundError(f"{folder}: no such multirun folder")
    compared = OmegaConf.select(cfg, "control.compare_with")
    if cfg.task == "control" and compared and not Path(compared).is_dir():
        raise FileNotFoundError(f"control.compare_with: {compared}: no such folder (a finished task=control run)")
    perceptual = OmegaConf.select(cfg, "loss.weights.perceptual") or 0
    if cfg.task in UNSUPERVISED_TRAINING and not kept and perceptual > 0:
        weights = OmegaConf.select(cfg, "loss.vgg_weights")
        if weights is None or not Path(weights).is_file():
            raise FileNotFoundError(
                f"loss.vgg_weights {weights}: no such file; the perceptual term (loss.weights.perceptual > 0) needs "
                "VGG16 ImageNet weights in a local file, or turn it off with loss.weights.perceptual=0"
            )


def _kept_initialisation(run_dir: Path | None) -> bool:
    """Whether ``run_dir`` holds a pipeline's unsupervised initialisation (its rerun reads no ``ckpt``)."""
    folder = None if run_dir is None else run_dir / "checkpoints"
    return folder is not None and any((folder / name).is_file() for name in ("unsup_final.pt", "unsup_final.ckpt"))


def check_data_folders(cfg: DictConfig) -> None:
    """The data's folders exist: ``data.root`` (not empty) and, where set, ``data.test_root`` and ``data.eval_root``;
    in the test layout, one folder a scene named in the splits (``data.scenes``' lists)."""
    data = cfg.get("data")
    layout = FOLDER_DATA.get(data.get("_target_")) if data is not None else None
    if layout is None:
        return
    root = Path(data.root)
    if not root.is_dir():
        raise FileNotFoundError(f"data.root {root}: no such folder (data={_data_name(data)} reads {layout} there)")
    if not any(root.iterdir()):
        raise InputError(f"data.root {root}: an empty folder (data={_data_name(data)} reads {layout} there)")
    for key in ("test_root", "eval_root"):
        folder = data.get(key)
        if folder and not Path(folder).is_dir():
            raise FileNotFoundError(f"data.{key} {folder}: no such folder")
    if layout != "the test layout" or data.get("layout"):  # patterns of its own: checked by the layout's parser
        return
    scenes = data.get("scenes") or {}
    for split in scenes:
        names = scenes[split]
        for name in [] if names is None or isinstance(names, str) else names:
            if not (root / str(name)).is_dir():
                raise FileNotFoundError(
                    f"data.root {root}: no folder {name}/ for the {split} scene {name!r} (the test layout: "
                    f"{TEST_LAYOUT.format(scene=name)})"
                )


def _data_name(data: DictConfig) -> str:
    return str(data.get("_target_")).rsplit(".", 1)[-1]
