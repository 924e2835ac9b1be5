"""Pseudo labels: a round of stages over files (infer -> filter -> fuse -> surface -> labels)."""

from mvsself.pseudo.labeler import PseudoLabeler, RoundResult, inference_levels, levels_for
from mvsself.pseudo.layout import RoundLayout
from mvsself.pseudo.manifest import StageDir
from mvsself.pseudo.runner import Stage, run_stage
from mvsself.pseudo.stages import Fusion, Inference, KeepAll, LabelSource

__all__ = [
    "Fusion",
    "Inference",
    "KeepAll",
    "LabelSource",
    "PseudoLabeler",
    "RoundLayout",
    "RoundResult",
    "Stage",
    "StageDir",
    "inference_levels",
    "levels_for",
    "run_stage",
]
