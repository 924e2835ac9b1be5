"""Lightning callbacks; PseudoLabelCallback runs the self-training's outer loop."""

from mvsself.callbacks.pseudo_label import PseudoLabelCallback

__all__ = ["PseudoLabelCallback"]
