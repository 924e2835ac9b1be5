"""LightningModules: the backbone wired to a loss and an optimiser; nothing else."""

from mvsself.systems.pseudo_supervised import PseudoSupervisedMVSModule
from mvsself.systems.unsupervised import UnsupervisedMVSModule

__all__ = ["PseudoSupervisedMVSModule", "UnsupervisedMVSModule"]
