"""Pseudo labels: a round of stages over files (infer -> filter -> fuse -> surface -> labels)."""

from mvsself.pseudo.labeler import Inference, PseudoLabeler, RoundResult, inference_levels, levels_for
from mvsself.pseudo.manifest import StageDir
from mvsself.pseudo.stages import Fusion

__all__ = ["Fusion", "Inference", "PseudoLabeler", "RoundResult", "StageDir", "inference_levels", "levels_for"]
