"""The config tree's schema: Hydra structured configs, registered in its ConfigStore under ``schema/``.

The parameter nodes (the consistency filter, the round's inference, fusion and surface, the synthetic
generator) are derived from the frozen dataclasses of :mod:`mvsself.params`, the one definition of their
fields, types and defaults, plus the ``_target_`` Hydra instantiates. The YAML files pull a schema into
their node through their defaults list (``- /schema/consistency@consistency``), so composition rejects a
key the schema does not have and a value of the wrong type, naming the key, before any task starts.
The values' own checks (ranges, combinations) run when the objects are instantiated.

Imports neither torch nor Open3D: ``--help`` and ``--cfg job`` compose with it.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Union

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from mvsself.params import (
    ConsistencyLabelsParams,
    ConsistencyParams,
    Fusion,
    GeneratorConfig,
    Inference,
    LabelCheckParams,
    LabelShiftParams,
    MeshLabelsParams,
    PoissonParams,
)


def _omegaconf_type(hint: Any) -> Any:
    """``hint`` as a type OmegaConf validates: ``X | None`` -> ``Optional[X]``, ``Sequence[X]`` ->
    ``list[X]``, a union of several types (which OmegaConf 2.3 does not check) -> ``Any``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (Union, types.UnionType):
        kept = [a for a in args if a is not type(None)]
        if len(kept) > 1:
            return Any
        inner = _omegaconf_type(kept[0])
        return inner | None if len(kept) < len(args) else inner
    if origin is Sequence:
        return list[_omegaconf_type(args[0])] if args else list
    return hint


# the parameter class of each schema's ``_target_`` (tasks/preflight.py checks a node's values with it, without
# importing the class it instantiates)
PARAMS_OF_TARGET: dict[str, type] = {}


def schema_of(params: type, target: str, name: str) -> type:
    """A structured-config dataclass ``name`` with ``params``' fields and defaults, typed for OmegaConf,
    after a ``_target_`` of ``target`` (the class that ``hydra.utils.instantiate`` builds from the node)."""
    PARAMS_OF_TARGET[target] = params
    hints = typing.get_type_hints(params)
    fields: list[tuple] = [("_target_", str, field(default=target))]
    for f in dataclasses.fields(params):
        default = (
            field(default_factory=f.default_factory)
            if f.default_factory is not dataclasses.MISSING
            else field(default=f.default)
        )
        fields.append((f.name, _omegaconf_type(hints[f.name]), default))
    schema = dataclasses.make_dataclass(name, fields)
    schema.__module__ = __name__
    return schema


ConsistencySchema = schema_of(ConsistencyParams, "mvsself.recon.ConsistencyFilter", "ConsistencySchema")
InferenceSchema = schema_of(Inference, "mvsself.pseudo.Inference", "InferenceSchema")
FusionSchema = schema_of(Fusion, "mvsself.pseudo.Fusion", "FusionSchema")
SurfaceSchema = schema_of(PoissonParams, "mvsself.recon.PoissonSurface", "SurfaceSchema")
GeneratorSchema = schema_of(GeneratorConfig, "mvsself.data.synthetic.GeneratorConfig", "GeneratorSchema")
MeshLabelsSchema = schema_of(MeshLabelsParams, "mvsself.pseudo.MeshLabels", "MeshLabelsSchema")
ConsistencyLabelsSchema = schema_of(
    ConsistencyLabelsParams, "mvsself.pseudo.ConsistencyLabels", "ConsistencyLabelsSchema"
)
LabelShiftSchema = schema_of(LabelShiftParams, "mvsself.recon.PhotometricShift", "LabelShiftSchema")
LabelCheckSchema = schema_of(LabelCheckParams, "mvsself.recon.PhotometricCheck", "LabelCheckSchema")


@dataclass
class LabelerSchema:
    """``mvsself.pseudo.PseudoLabeler``: ``consistency: null`` turns filtering off, ``surface: null`` MLF."""

    _target_: str = "mvsself.pseudo.PseudoLabeler"
    label_thresholds: list[float] = MISSING
    label_thresholds_unit: str = "scene"  # "scene" or "interval" (the scenes' depth intervals)
    inference: InferenceSchema = MISSING
    consistency: ConsistencySchema | None = MISSING
    fusion: FusionSchema = MISSING
    surface: SurfaceSchema | None = MISSING
    labels: Any = MISSING  # a MeshLabelsSchema or ConsistencyLabelsSchema node (conf/pseudo/labels)
    per_round: dict[str, Any] = MISSING
    shift: LabelShiftSchema | None = MISSING  # null: the labels as made (conf/pseudo/shift)
    check: LabelCheckSchema | None = MISSING  # null: every label kept (conf/pseudo/check)


@dataclass
class RoundsCallbackSchema:
    """``mvsself.callbacks.PseudoLabelCallback``, the outer loop: its rounds come from the ``pseudo`` node."""

    _target_: str = "mvsself.callbacks.PseudoLabelCallback"
    root: str = MISSING
    checkpoint_dir: str | None = MISSING
    rounds: int = MISSING
    epochs_per_round: int = MISSING
    weights: str = MISSING
    progress: bool = MISSING
    labeler: LabelerSchema = MISSING


@dataclass
class SynthesisTermSchema:
    """``pseudo.synthesis``: the unsupervised loss beside the labels while self-training
    (``systems.PseudoSupervisedMVSModule``'s ``synthesis_weight``, ``synthesis_where`` and ``synthesis_unit``)."""

    weight: float = MISSING
    where: str = MISSING
    unit: str = MISSING


@dataclass
class PseudoSchema:
    """The ``pseudo`` group: the self-training's rounds, the consistency filter the labels are kept by
    (``consistency``, which the labeler refers to) and the callback that runs them. Values: conf/pseudo/."""

    rounds: int = MISSING
    epochs_per_round: int = MISSING
    batches_per_epoch: int | None = MISSING
    weights: str = MISSING
    loss: str = MISSING
    min_spread: float = MISSING
    lr: float | None = MISSING
    synthesis: SynthesisTermSchema = MISSING
    consistency: ConsistencySchema = MISSING
    labels: Any = MISSING  # its schema comes with its file in conf/pseudo/labels
    per_round: dict[str, Any] = MISSING
    shift: LabelShiftSchema | None = MISSING  # its file in conf/pseudo/shift
    check: LabelCheckSchema | None = MISSING  # its file in conf/pseudo/check
    callback: RoundsCallbackSchema = MISSING


@dataclass
class PhotosSchema:
    """The ``photos`` group: ``task=sfm`` (a folder of photographs -> structure from motion -> one scene of the
    MVSNet test layout) and ``task=import_colmap`` (an existing COLMAP model and its photographs -> the same).
    Values and their meaning: conf/photos/default.yaml; the stages' parameters are
    ``mvsself.photos.sfm.SfmParams`` and ``mvsself.photos.ImportParams`` (sizes in pixels, width then height)."""

    images: str | None = MISSING
    model: str | None = MISSING
    out: str = MISSING
    scene: str | None = MISSING
    work_dir: str | None = MISSING
    overwrite: bool = MISSING
    matcher: str = MISSING
    exhaustive_max_images: int = MISSING
    sequential_overlap: int = MISSING
    camera_model: str = MISSING
    single_camera: bool = MISSING
    refine_principal_point: bool = MISSING
    principal_point_min_images: int = MISSING
    max_features: int = MISSING
    max_image_size: int = MISSING
    num_threads: int = MISSING
    seed: int = MISSING
    image_size: list[int] | None = MISSING
    max_side: int | None = MISSING
    depth_num: int = MISSING
    n_sources: int = MISSING
    progress: bool = MISSING
    verbose: bool = MISSING


SCHEMAS = {
    "consistency": ConsistencySchema,
    "inference": InferenceSchema,
    "fusion": FusionSchema,
    "surface": SurfaceSchema,
    "generator": GeneratorSchema,
    "mesh_labels": MeshLabelsSchema,
    "consistency_labels": ConsistencyLabelsSchema,
    "label_shift": LabelShiftSchema,
    "label_check": LabelCheckSchema,
    "pseudo": PseudoSchema,
    "photos": PhotosSchema,
}


def register_schemas() -> None:
    """Every schema as ``schema/<name>`` in Hydra's ConfigStore (again: the same entries)."""
    store = ConfigStore.instance()
    for name, node in SCHEMAS.items():
        store.store(group="schema", name=name, node=node)
