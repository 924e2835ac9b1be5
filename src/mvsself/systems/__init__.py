"""LightningModules: the backbone wired to a loss and an optimiser; nothing else."""

from mvsself.systems.unsupervised import UnsupervisedMVSModule

__all__ = ["UnsupervisedMVSModule"]
