"""The config schema (src/mvsself/conf/schema.py): a bad key or value fails at composition naming the key,
sweeps and instantiation work through it, and the shipped configs build the objects they built before it."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_module
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate

from mvsself.conf import schema
from mvsself.params import ConsistencyParams, Fusion, GeneratorConfig, Inference, PoissonParams
from mvsself.pseudo.stages import KeepAll

ROOT = Path(__file__).resolve().parents[1]


def _compose(overrides=()):
    with initialize_config_module("mvsself.conf", version_base="1.3"):
        return compose("config", overrides=["paths.output_dir=/tmp/unused", *overrides])


def _composition_error(overrides) -> str:
    """The message of a failed composition, with the OmegaConf error that caused it (it names the key)."""
    with pytest.raises(ConfigCompositionException) as caught:
        _compose(overrides)
    return f"{caught.value}\n{caught.value.__cause__}"


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("pseudo.consistency.rmax=1", "rmax"),
        ("pseudo.r_max=1", "r_max"),  # the flat alias is gone: pseudo.consistency.r_max
        ("eval.consistency.nmin=1", "nmin"),
        ("data.generator.n_view=3", "n_view"),
        ("pseudo.callback.labeler.surface.dept=9", "dept"),
        ("pseudo.callback.labeler.fusion.voxel=1", "voxel"),
        ("pseudo.callback.labeler.inference.image_sets=hr", "image_sets"),
        ("pseudo.synthesis.wieght=1", "wieght"),
    ],
)
def test_a_typo_in_an_override_fails_naming_the_key(override, key):
    message = _composition_error([override])
    assert f"Key '{key}' not in" in message and f"full_key: {override.split('=')[0]}" in message


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("pseudo.consistency.n_min=abc", "pseudo.consistency.n_min"),
        ("pseudo.consistency.relative=maybe", "pseudo.consistency.relative"),
        ("eval.consistency.r_max=far", "eval.consistency.r_max"),
        ("data.generator.n_views=many", "data.generator.n_views"),
        ("data.generator.image_size=128", "data.generator.image_size"),
        ("pseudo.callback.labeler.surface.depth=1.5", "pseudo.callback.labeler.surface.depth"),
        ("pseudo.rounds=two", "pseudo.rounds"),
        ("pseudo.synthesis.weight=strong", "pseudo.synthesis.weight"),
    ],
)
def test_a_value_of_the_wrong_type_fails_naming_the_key(override, key):
    assert f"full_key: {key}" in _composition_error([override])


def test_a_typo_in_a_preset_file_fails_at_start_up_naming_the_key(tmp_path):
    (tmp_path / "experiment").mkdir()
    (tmp_path / "experiment" / "typo.yaml").write_text(
        "# @package _global_\npseudo:\n  callback:\n    labeler:\n      surface:\n        octree_depth: 9\n"
    )
    args = [sys.executable, str(ROOT / "run.py"), "--config-dir", str(tmp_path), "experiment=typo", "--cfg", "job"]
    run = subprocess.run(args, capture_output=True, text=True)
    assert run.returncode != 0 and "Key 'octree_depth' not in 'SurfaceSchema'" in run.stderr
    assert "full_key: pseudo.callback.labeler.surface.octree_depth" in run.stderr


def test_the_command_line_names_a_typo_key_at_start_up():
    args = [sys.executable, str(ROOT / "run.py"), "pseudo.consistency.rmax=1", "--cfg", "job"]
    run = subprocess.run(args, capture_output=True, text=True)
    assert run.returncode != 0 and "Key 'rmax' not in 'ConsistencySchema'" in run.stderr


def test_a_sweep_over_the_consistency_node_composes_one_labeler_per_cell():
    """Each cell of ``-m pseudo.consistency.r_max=1,4 pseudo.consistency.n_min=0,3``, as the basic sweeper makes
    them, composes; the labeler filters with the cell's values (the one node it refers to)."""
    parsed = OverridesParser.create().parse_overrides(["pseudo.consistency.r_max=1,4", "pseudo.consistency.n_min=0,3"])
    cells = [
        [f"{o.key_or_group}={r}", f"{p.key_or_group}={n}"]
        for o, p in [parsed]
        for r in o.sweep_string_iterator()
        for n in p.sweep_string_iterator()
    ]
    seen = set()
    for cell in cells:
        cfg = _compose(cell)
        labeler = instantiate(cfg.pseudo.callback.labeler)
        seen.add((labeler.consistency.r_max, labeler.consistency.n_min))
        assert labeler.consistency == instantiate(cfg.pseudo.consistency)
    assert seen == {(1.0, 0), (1.0, 3), (4.0, 0), (4.0, 3)}


def test_filtering_off_and_a_relative_tolerance_are_set_on_the_one_node():
    off = _compose(["+experiment/ablation/filtering=off"])
    assert isinstance(instantiate(off.pseudo.callback.labeler).consistency, KeepAll)
    relative = instantiate(_compose(["pseudo.consistency.relative=true", "pseudo.consistency.r_max=0.01"]).pseudo)
    assert relative.consistency.relative and relative.consistency.r_max == 0.01
    assert relative.callback.labeler.consistency == relative.consistency


# The objects the shipped configs built before the schema (values recorded from that code).
DEFAULT_INFERENCE = dict(image_set="hr", image_size=None, n_levels=None, n_src_views=2, light=None, autocast="auto")
DEFAULT_SURFACE = dict(density_quantile=0.05, scale=1.1, point_weight=4.0, samples_per_node=1.5)
EVAL_CONSISTENCY = dict(r_max=0.01, relative=True, n_min=2, n_neighbors=None, average=True, unique=False)


def test_the_default_config_builds_the_objects_it_built_before():
    from mvsself.recon import ConsistencyFilter, PoissonSurface

    cfg = _compose()
    labeler = instantiate(cfg.pseudo.callback.labeler)
    assert labeler.inference == Inference(**DEFAULT_INFERENCE, num_workers=None)
    assert labeler.consistency == ConsistencyFilter(r_max=2.0, relative=False, n_min=2, n_neighbors=10, average=True)
    assert labeler.fusion == Fusion(knn=20, voxel_size=None)
    assert labeler.surface == PoissonSurface(depth=8, **DEFAULT_SURFACE, min_points=100, n_threads=1, max_distance=None)
    assert labeler.label_thresholds == (2.0, 4.0, 8.0)
    assert instantiate(cfg.eval.consistency) == ConsistencyFilter(**EVAL_CONSISTENCY)
    callback = instantiate(cfg.pseudo.callback)
    assert (callback.rounds, callback.epochs_per_round, callback.weights) == (2, 1, "continue")
    generator = instantiate(cfg.data.generator)
    expected = GeneratorConfig(image_size=(128, 96), n_views=25, train_scans=[1, 2, 3], val_scans=[4], test_scans=[5])
    assert generator == expected and generator.fingerprint() == expected.fingerprint()


def test_the_gpu_and_tanks_presets_build_the_objects_they_built_before():
    from mvsself.recon import ConsistencyFilter, PoissonSurface

    gpu = instantiate(_compose(["pseudo=gpu"]).pseudo.callback.labeler)
    assert gpu.consistency == ConsistencyFilter(r_max=2.0, n_min=2, n_neighbors=None, min_confidence=0.8, average=True)
    assert gpu.fusion == Fusion(knn=20, voxel_size=0.2)
    assert gpu.surface == PoissonSurface(depth=11, **DEFAULT_SURFACE, min_points=100, n_threads="per_rank")
    assert gpu.inference.n_src_views == 4 and gpu.inference.autocast is None
    tanks = instantiate(_compose(["experiment=tanks_finetune"]).pseudo.callback.labeler)
    assert tanks.consistency == dataclasses.replace(gpu.consistency, r_max=0.01, relative=True)
    main = instantiate(_compose(["experiment=main"]).eval.consistency)
    assert main == ConsistencyFilter(
        r_max=None,
        relative=True,
        disparity_max=0.13,
        min_confidence=0.8,
        n_min=2,
        n_neighbors=None,
        average=True,
        unique=True,
    )
    assert main.unique  # the reference's fusibile: each pixel used once


@pytest.mark.parametrize(
    ("node", "params"),
    [
        (schema.ConsistencySchema, ConsistencyParams),
        (schema.InferenceSchema, Inference),
        (schema.FusionSchema, Fusion),
        (schema.SurfaceSchema, PoissonParams),
        (schema.GeneratorSchema, GeneratorConfig),
    ],
)
def test_each_parameter_schema_has_its_dataclass_fields_and_defaults(node, params):
    fields = {f.name: f for f in dataclasses.fields(node)}
    assert list(fields) == ["_target_", *(f.name for f in dataclasses.fields(params))]
    defaults = {f.name: getattr(node(), f.name) for f in dataclasses.fields(params)}
    assert defaults == {f.name: getattr(params(), f.name) for f in dataclasses.fields(params)}


def test_the_schema_module_imports_without_torch():
    run = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import mvsself.conf.schema"], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr
    heavy = [line for line in run.stderr.splitlines() if any(m in line for m in ("torch", "lightning", "open3d"))]
    assert not heavy
