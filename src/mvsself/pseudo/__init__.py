"""Pseudo labels: a round of stages over files (infer -> filter -> the label strategy's stages -> labels)."""

from mvsself.pseudo.labeler import PseudoLabeler, RoundResult, inference_levels, levels_for
from mvsself.pseudo.layout import RoundLayout
from mvsself.pseudo.manifest import StageDir
from mvsself.pseudo.runner import Stage, run_stage
from mvsself.pseudo.stages import Fusion, Inference, KeepAll, LabelSource
from mvsself.pseudo.strategies import ConsistencyLabels, LabelStrategy, MeshLabels

__all__ = [
    "ConsistencyLabels",
    "Fusion",
    "Inference",
    "KeepAll",
    "LabelSource",
    "LabelStrategy",
    "MeshLabels",
    "PseudoLabeler",
    "RoundLayout",
    "RoundResult",
    "Stage",
    "StageDir",
    "inference_levels",
    "levels_for",
    "run_stage",
]
