"""Datasets: folder layouts -> scenes -> samples, and the LightningDataModules that serve them."""

from mvsself.data.datamodules import (
    DTUDataModule,
    FolderDataModule,
    MVSDataModule,
    SyntheticDataModule,
    TanksDataModule,
)
from mvsself.data.dataset import MVSDataset, pseudo_label_path, pseudo_spread_path
from mvsself.data.layouts import (
    DTUTrainingLayout,
    TestLayout,
    parse_dtu_training_scan,
    parse_test_layout_scene,
    read_scan_list,
)

__all__ = [
    "DTUDataModule",
    "DTUTrainingLayout",
    "FolderDataModule",
    "MVSDataModule",
    "MVSDataset",
    "SyntheticDataModule",
    "TanksDataModule",
    "TestLayout",
    "parse_dtu_training_scan",
    "parse_test_layout_scene",
    "pseudo_label_path",
    "pseudo_spread_path",
    "read_scan_list",
]
