"""conf/experiment: every preset composes as written, sets only keys the code reads, and trains a step.

Three disciplines, applied to every file in conf/experiment (a new preset is picked up by the
parametrisation) and to the option files of its sub-groups (the ablation's axes):

* nothing a preset sets is parsed and ignored: each key is either an argument of the component it
  lands in (the ``_target_`` above it, by signature) or an existing setting that the code reads
  (``cfg.<path>`` in src/, or interpolated into a component); sweep parameters likewise, and every
  cell of a preset's sweep composes;
* nothing overrides a preset: every value it sets is the value of the composed config;
* it runs: data module, model, loss and callbacks instantiate, and each training stage of its task
  takes one optimiser step. Full-scale (DTU / Tanks / GPU) presets are composed as written and
  their key values asserted; then only what this CPU cannot provide is replaced: the data by one
  tiny synthetic scan shared by the module (keeping the preset's source views, label source and
  image set), the trainer by the CPU one, one step and one one-batch pseudo-label round.
"""

from __future__ import annotations

import inspect
import itertools
import re
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import get_object, instantiate
from omegaconf import DictConfig, OmegaConf, open_dict

from mvsself.recon import ConsistencyFilter

from support import CONF, ROOT, generator_overrides, tiny_generator

EXPERIMENTS = CONF / "experiment"
PRESETS = sorted(p.stem for p in EXPERIMENTS.glob("*.yaml"))
# Option files of sub-groups (experiment/ablation/mlf/off.yaml -> ("experiment/ablation/mlf", "off")).
PARTS = sorted((str(p.parent.relative_to(CONF)), p.stem) for p in EXPERIMENTS.glob("*/**/*.yaml"))
SOURCES = "\n".join(p.read_text() for p in [ROOT / "run.py", *(ROOT / "src" / "mvsself").rglob("*.py")])
# The training stages each task runs, in order (the pipeline: initialisation, then self-training).
STAGES = {
    "pipeline": ("train_unsup", "self_train"),
    "train_unsup": ("train_unsup",),
    "train_sup": ("train_sup",),
    "self_train": ("self_train",),
}
# Paper-critical values of the full-scale presets (what each must keep to reproduce its table).
DTU, TANKS = "mvsself.data.DTUDataModule", "mvsself.data.TanksDataModule"
FULL_SCALE = {
    "main": {
        "task": "pipeline",
        "data._target_": DTU,
        "trainer.accelerator": "gpu",
        "hydra.runtime.choices.pseudo": "gpu",
        "pseudo.rounds": 2,
        "pseudo.callback.labeler.inference.image_set": "hr",
        "pseudo.callback.labeler.surface.depth": 11,
        "data.batch_size": 16,
        "eval.consistency.min_confidence": 0.8,
    },
    "synthesis": {
        "task": "train_unsup",
        "data._target_": DTU,
        "trainer.accelerator": "gpu",
        "sweep": {"loss.synthesis": "probability,depth"},
    },
    "ablation": {
        "task": "self_train",
        "data._target_": DTU,
        "trainer.accelerator": "gpu",
        "hydra.runtime.choices.pseudo": "gpu",
        "pseudo.rounds": 2,
    },
    "iterations": {"task": "pipeline", "data._target_": DTU, "trainer.accelerator": "gpu", "pseudo.rounds": 4},
    "supervised": {
        "task": "train_sup",
        "data._target_": DTU,
        "data.depth_source.train": "gt",
        "trainer.accelerator": "gpu",
        "trainer.max_epochs": 40,
    },
    "tanks_finetune": {
        "task": "self_train",
        "data._target_": TANKS,
        "data.scenes.train": "training",
        "data.scenes.test": "intermediate",
        "trainer.accelerator": "gpu",
        "pseudo.callback.labeler.inference.image_set": "train",
        "pseudo.callback.labeler.inference.image_size": None,
        "pseudo.consistency.relative": True,
        "pseudo.consistency.r_max": 0.01,
    },
}
ABLATION_AXES = {
    "+experiment/ablation/inference": "lri,hrr",
    "+experiment/ablation/filtering": "on,off",
    "+experiment/ablation/mlf": "on,off",
}


# ---------------------------------------------------------------------------------------------
# helpers


def _compose(overrides=(), hydra=False) -> DictConfig:
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=hydra)


def _raw(path: Path) -> dict:
    """A preset file as written: its defaults list and its body (unresolved)."""
    return OmegaConf.to_container(OmegaConf.load(path), resolve=False)


def _group_choices(raw: dict) -> list[str]:
    """``- override /data: dtu`` entries of a preset's defaults list as overrides (``data=dtu``)."""
    out = []
    for entry in raw.get("defaults", []):
        assert isinstance(entry, dict) and len(entry) == 1, f"unexpected defaults entry {entry!r}"
        ((key, option),) = entry.items()
        out.append(f"{key.removeprefix('override ').strip().lstrip('/')}={option}")
    return out


def _leaves(node, prefix=""):
    """(dotted key, value) of every non-mapping value under ``node``."""
    for key, value in node.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and value and path != "hydra.sweeper.params":
            yield from _leaves(value, path + ".")
        else:
            yield path, value


def _body(raw: dict) -> list[tuple[str, object]]:
    return list(_leaves({k: v for k, v in raw.items() if k != "defaults"}))


def _select(cfg: DictConfig, key: str):
    """The unresolved value at dotted ``key`` (``KeyError`` when absent)."""
    node = OmegaConf.to_container(cfg, resolve=False)
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(key)
        node = node[part]
    return node


def _parameters(target: str) -> set[str]:
    """Named constructor arguments of ``target``, following ``**kwargs`` up the class hierarchy."""
    obj = get_object(target)
    classes = inspect.getmro(obj) if inspect.isclass(obj) else ()
    functions = [c.__init__ for c in classes if "__init__" in vars(c)] if classes else [obj]
    names: set[str] = set()
    for function in functions:
        params = inspect.signature(function).parameters.values()
        names |= {p.name for p in params if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
        if not any(p.kind == p.VAR_KEYWORD for p in params):
            break
    return names - {"self"}


def _steps(names: list[str]) -> str:
    """Regex of reading ``names`` one after another: ``.name``, ``.get("name")`` or ``["name"]``."""
    return "".join(rf"(?:\.{n}\b|\.get\([\"']{n}[\"']|\[[\"']{n}[\"']\])" for n in names)


def _read_by_code(parts: list[str]) -> bool:
    """``cfg.a.b.c`` in src/, or ``cfg.a.b`` passed whole and ``cfg.c`` read from it (``def f(cfg): cfg.c``)."""
    if re.search("cfg" + _steps(parts), SOURCES):
        return True
    return any(
        re.search("cfg" + _steps(parts[:i]) + r"(?![\w.\[])", SOURCES) and re.search("cfg" + _steps(parts[i:]), SOURCES)
        for i in range(1, len(parts))
    )


def check_key_is_used(cfg: DictConfig, base: DictConfig, key: str) -> str:
    """Who consumes ``key`` of the composed ``cfg``; fails when nothing would (see the module doc)."""
    parts = key.split(".")
    if parts[0] == "hydra":
        _select(base, key)  # Hydra reads its own node; the key must be one of its settings
        return "hydra"
    for i in range(len(parts) - 1, 0, -1):
        node = OmegaConf.select(cfg, ".".join(parts[:i]), throw_on_resolution_failure=False)
        if isinstance(node, DictConfig) and "_target_" in node:
            if parts[i] in ("_target_", "_partial_", "_convert_", "_recursive_"):
                return "hydra"
            accepted = _parameters(node._target_)
            assert parts[i] in accepted, f"{key}: {node._target_} takes no {parts[i]!r} (it takes {sorted(accepted)})"
            return node._target_
    try:
        _select(base, key)
    except KeyError:
        pytest.fail(f"{key} is not a setting of the composed config: a preset may only set existing keys")
    text = OmegaConf.to_yaml(base)
    interpolated = "${" + key + "}" in text or "${oc.select:" + key + "," in text
    assert interpolated or _read_by_code(parts), f"{key}: no code reads it and no component interpolates it"
    return "code"


def _sweep_cells(params: dict) -> list[list[str]]:
    keys = list(params)
    values = [str(params[k]).split(",") for k in keys]
    return [[f"{k}={v}" for k, v in zip(keys, cell, strict=True)] for cell in itertools.product(*values)]


# ---------------------------------------------------------------------------------------------
# composition


def test_presets_and_parts_are_found():
    assert {"main", "main_cpu", "ablation", "ablation_cpu", "supervised", "tanks_finetune"} <= set(PRESETS)
    assert set(FULL_SCALE) <= set(PRESETS)
    assert {(k.lstrip("+"), o) for k, v in ABLATION_AXES.items() for o in v.split(",")} <= set(PARTS)


@pytest.mark.parametrize("name", PRESETS)
def test_naming_scheme_cpu_or_full_scale(name):
    """``<name>_cpu`` runs on the CPU trainer; every other preset is full scale: GPU, real data."""
    cfg = _compose([f"experiment={name}"])
    if name.endswith("_cpu"):
        assert cfg.trainer.accelerator == "cpu"
    else:
        assert cfg.trainer.accelerator == "gpu" and cfg.data._target_ != "mvsself.data.SyntheticDataModule"


@pytest.mark.parametrize(
    "key",
    [
        "trainer.max_step",  # a typo of a Trainer argument
        "pseudo.callback.labeler.inference.image_sets",  # ... of a dataclass field
        "data.scenes",  # an argument of another data module (Tanks), not of DTU's
        "pseudo.roundz",  # a setting nothing reads
        "eval.consistency_r_max",
    ],
)
def test_the_key_check_catches_ignored_keys(key):
    base = _compose(["data=dtu"], hydra=True)
    cfg = _compose(["data=dtu", f"+{key}=1"], hydra=True)
    with pytest.raises((AssertionError, pytest.fail.Exception)):
        check_key_is_used(cfg, base, key)
    assert check_key_is_used(cfg, base, "data.test_root") == "mvsself.data.DTUDataModule"
    assert check_key_is_used(cfg, base, "pseudo.rounds") == "code"


@pytest.mark.parametrize("name", PRESETS)
def test_preset_sets_only_keys_the_code_uses(name):
    path = EXPERIMENTS / f"{name}.yaml"
    assert path.read_text().startswith("# @package _global_\n"), f"{path.name} must start with '# @package _global_'"
    raw = _raw(path)
    base = _compose(_group_choices(raw), hydra=True)
    cfg = _compose([f"experiment={name}"], hydra=True)
    for key, _ in _body(raw):
        check_key_is_used(cfg, base, key)
    params = (raw.get("hydra") or {}).get("sweeper", {}).get("params") or {}
    for key in params:
        group = key.lstrip("+~")
        if (CONF / group).is_dir():
            options = {p.stem for p in (CONF / group).glob("*.yaml")}
            assert set(str(params[key]).split(",")) <= options, f"{key}: options {sorted(options)}"
        else:
            check_key_is_used(cfg, base, group)


@pytest.mark.parametrize("group,option", PARTS)
def test_sub_group_options_set_only_keys_the_code_uses(group, option):
    path = CONF / group / f"{option}.yaml"
    assert path.read_text().startswith("# @package _global_\n")
    raw = _raw(path)
    assert "defaults" not in raw
    base = _compose(hydra=True)
    cfg = _compose([f"+{group}={option}"], hydra=True)
    for key, value in _body(raw):
        check_key_is_used(cfg, base, key)
        assert _select(cfg, key) == value


@pytest.mark.parametrize("name", PRESETS)
def test_nothing_overrides_a_preset(name):
    raw = _raw(EXPERIMENTS / f"{name}.yaml")
    cfg = _compose([f"experiment={name}"], hydra=True)
    for key, value in _body(raw):
        composed = _select(cfg, key)
        if isinstance(value, dict) and key != "hydra.sweeper.params":
            composed = {k: composed.get(k) for k in value}  # a mapping merges into the group's
        elif key == "hydra.sweeper.params":
            composed = {k: str(v) for k, v in composed.items()}
            value = {k: str(v) for k, v in value.items()}
        assert composed == value, f"{key}: the preset sets {value!r}, the composed config has {composed!r}"


@pytest.mark.parametrize("name", sorted(FULL_SCALE))
def test_full_scale_preset_as_written(name, tmp_path):
    cfg = _compose([f"experiment={name}", f"paths.output_dir={tmp_path}"], hydra=True)
    expected = dict(FULL_SCALE[name])
    sweep = expected.pop("sweep", None)
    if sweep is not None:
        assert {k: str(v) for k, v in cfg.hydra.sweeper.params.items()} == sweep
    for key, value in expected.items():
        actual = _select(cfg, key)
        assert actual == value, f"{name}: {key} is {actual!r}, expected {value!r}"
    assert not name.endswith("_cpu") and cfg.data._target_ != "mvsself.data.SyntheticDataModule"
    # the components build as written (a GPU trainer needs a GPU: its settings are checked above)
    datamodule = instantiate(cfg.data, _convert_="all")
    assert hasattr(datamodule, "train_dataloader") and datamodule.batch_size == cfg.data.batch_size
    assert sum(p.numel() for p in instantiate(cfg.model).parameters()) == 551_585
    assert instantiate(cfg.loss).synthesis == cfg.loss.synthesis
    assert instantiate(cfg.eval.consistency).n_min == cfg.eval.consistency.n_min
    if cfg.task in ("pipeline", "self_train") or FULL_SCALE[name].get("task") in ("pipeline", "self_train"):
        callback = instantiate(cfg.pseudo.callback)
        assert callback.rounds == cfg.pseudo.rounds
        assert callback.labeler.consistency.r_max == cfg.pseudo.consistency.r_max


@pytest.mark.parametrize("name", [n for n in PRESETS if n.startswith("ablation")])
def test_ablation_grid_is_lri_hrr_by_filtering_by_mlf(name, tmp_path):
    cfg = _compose([f"experiment={name}"], hydra=True)
    assert {k: str(v) for k, v in cfg.hydra.sweeper.params.items()} == ABLATION_AXES
    seen = set()
    for cell in _sweep_cells(cfg.hydra.sweeper.params):
        job = _compose([f"experiment={name}", f"paths.output_dir={tmp_path}", *cell])
        labeler = instantiate(job.pseudo.callback.labeler)
        filtering = isinstance(labeler.consistency, ConsistencyFilter)  # "off": KeepAll
        seen.add((labeler.inference.image_set, filtering, labeler.surface is not None))
        if filtering:  # "on" keeps the pseudo config's filter and surface as they are
            assert labeler.consistency == instantiate(job.pseudo.consistency)
        if labeler.surface is not None:
            assert labeler.surface.depth == job.pseudo.callback.labeler.surface.depth
    assert seen == set(itertools.product(["train", "hr"], [True, False], [True, False]))


SWEEPS = [n for n in PRESETS if "sweeper" in (_raw(EXPERIMENTS / f"{n}.yaml").get("hydra") or {})]


@pytest.mark.parametrize("name", SWEEPS)
def test_every_cell_of_a_preset_sweep_composes(name, tmp_path):
    cfg = _compose([f"experiment={name}"], hydra=True)
    cells = _sweep_cells(cfg.hydra.sweeper.params)
    assert len(cells) > 1
    for cell in cells:
        job = _compose([f"experiment={name}", f"paths.output_dir={tmp_path}", *cell])
        for override in cell:
            key, value = override.split("=", 1)
            if not key.startswith("+"):
                assert str(OmegaConf.select(job, key)) == value, override
        instantiate(job.loss)
        instantiate(job.pseudo.callback)


# ---------------------------------------------------------------------------------------------
# one training step


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Tensors this small gain nothing from a second thread, and where other work shares the two
    cores its barrier waits cost seconds a step (measured: 6 views 0.34 s on one thread, 1.2-7.7 s on two)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One tiny synthetic training scan for every preset (32x24, high resolution 64x48, 6 views, one
    light: a pseudo-label round takes about a second) and a random-init start checkpoint."""
    from mvsself.data.synthetic import generate_dataset
    from mvsself.models import CVPMVSNet

    generator = tiny_generator(image_size=(32, 24), n_views=6, n_lights=1, test_light=0, val_scans=[], test_scans=[])
    root = tmp_path_factory.mktemp("experiment_data")
    generate_dataset(root, generator, progress=False)
    torch.manual_seed(0)
    ckpt = root / "start.ckpt"
    torch.save({"state_dict": CVPMVSNet().state_dict()}, ckpt)
    data = _compose([f"data.root={root}", *generator_overrides(generator)]).data
    return data, str(ckpt)


def _preset_value(raw: dict, key: str, default):
    value = raw.get(key, default)
    return default if value is None else value


def smoke_config(name: str, tiny, run_dir: Path) -> tuple[DictConfig, str]:
    """The preset as composed, with only what a 2-core CPU cannot provide replaced (module doc)."""
    raw = _raw(EXPERIMENTS / f"{name}.yaml")
    cfg = _compose(
        [
            f"experiment={name}",
            f"paths.output_dir={run_dir}",
            "callbacks.progress_bar.refresh_rate=0",
            "pseudo.callback.progress=false",
        ]
    )
    tiny_data, start_ckpt = tiny
    with open_dict(cfg):
        assert cfg.task == _preset_value(raw, "task", cfg.task)
        if cfg.task == "self_train" and not cfg.ckpt:  # the command line gives it (README)
            cfg.ckpt = start_ckpt
        # data: the tiny set, with the preset's sources, label source and image set (it has no
        # held-out or test scans: evaluation is not what this test measures); batches of at most 2
        data = OmegaConf.create(OmegaConf.to_container(tiny_data, resolve=False))
        for key in ("n_src_views", "depth_source", "image_set"):
            data[key] = cfg.data[key]
        data.batch_size = min(int(cfg.data.batch_size), 2)
        cfg.data = data
        if cfg.trainer.accelerator != "cpu":
            cfg.trainer = _compose(["trainer=cpu", f"paths.output_dir={run_dir}"]).trainer
        cfg.trainer.max_steps = 1
        cfg.trainer.limit_val_batches = 0
        cfg.trainer.num_sanity_val_steps = 0
        # one round of one batch; a small octree; HRR by size at twice the tiny training size
        cfg.pseudo.rounds = cfg.pseudo.epochs_per_round = cfg.pseudo.batches_per_epoch = 1
        labeler = cfg.pseudo.callback.labeler
        if labeler.consistency is not None:  # a random start network agrees with little: loosen, so pixels get labels
            consistency = cfg.pseudo.consistency
            consistency.r_max, consistency.n_min = (0.5 if consistency.relative else 50.0), 0
            consistency.min_confidence = None
        if labeler.surface is not None:
            labeler.surface.depth = 6
            labeler.surface.max_distance = None
        labeler.inference.autocast = "auto"  # bf16 where the CPU has it (the GPU presets' fp32 is slow here)
        if labeler.inference.image_size is not None:
            labeler.inference.image_size = [2 * s for s in tiny_data.generator.image_size]
    return cfg, cfg.task


@pytest.mark.parametrize("name", PRESETS)
def test_preset_trains_one_step(name, tiny, tmp_path):
    from mvsself.tasks.self_train import self_train, train_sup
    from mvsself.tasks.train import train_unsup

    cfg, task = smoke_config(name, tiny, tmp_path)
    if task not in STAGES:
        pytest.skip(f"task={task} trains nothing")
    # what the stages build, built once here so a failure names the component
    assert instantiate(cfg.data, _convert_="all").batch_size == cfg.data.batch_size
    instantiate(cfg.model)
    instantiate(cfg.loss)
    instantiate(cfg.pseudo.callback)
    checkpoints = tmp_path / "checkpoints"
    checkpoints.mkdir()
    run = {
        "train_unsup": lambda c, m: train_unsup(c, tmp_path, m, evaluate=False),
        "train_sup": lambda c, m: train_sup(c, tmp_path, m),
        "self_train": lambda c, m: self_train(c, tmp_path, m, evaluate=False),
    }
    prefix = {"train_unsup": "unsup", "train_sup": "sup", "self_train": "self"}
    for stage in STAGES[task]:
        stage_cfg = cfg.copy()
        if task == "pipeline" and stage == "self_train":  # as the pipeline: from the initialisation
            with open_dict(stage_cfg):
                stage_cfg.ckpt = str(checkpoints / "unsup_final.pt")
        metrics: dict = {}
        run[stage](stage_cfg, metrics)
        last = torch.load(checkpoints / f"{prefix[stage]}-last.ckpt", map_location="cpu", weights_only=False)
        assert last["global_step"] == 1, stage
        if stage == "self_train":
            assert (checkpoints / "iter1.pt").is_file()
            assert 0 < metrics["pseudo/iter1/coverage"] <= 1
