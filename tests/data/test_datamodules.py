import shutil

import numpy as np
import pytest
import torch

from mvsself.data import MVSDataset, SyntheticDataModule, parse_dtu_training_scan, pseudo_label_path
from mvsself.io import MVSFormatError, write_image, write_pfm


def _module(root, cfg, **kwargs):
    params = dict(
        n_src_views={"train": 2, "val": 2, "test": 3},
        depth_source={"train": "none", "val": "gt", "test": "gt"},
        lights={"train": None, "val": [cfg.test_light], "test": [cfg.test_light]},
        batch_size=2,
    )
    params.update(kwargs)
    return SyntheticDataModule(str(root), cfg, **params)


def test_synthetic_datamodule_batches(tiny_synthetic):
    root, cfg = tiny_synthetic
    dm = _module(root, cfg)
    assert dm.prepare_data(progress=False) == {"data/scans_generated": 0.0}  # already complete: nothing redone
    batch = next(iter(dm.train_dataloader()))
    w, h = cfg.image_size
    assert batch["images"].shape == (2, 3, 3, h, w) and batch["images"].dtype == torch.float32
    assert batch["intrinsics"].shape == (2, 3, 3, 3) and batch["extrinsics"].shape == (2, 3, 4, 4)
    assert batch["depth_min"].shape == (2,) and "depth" not in batch  # no labels for training by default
    assert len(dm._datasets["train"]) == len(cfg.train_scans) * cfg.n_views * cfg.n_lights
    val = next(iter(dm.val_dataloader()))
    assert val["depth"].shape == (1, h, w) and val["depth_mask"].any()
    test = next(iter(dm.test_dataloader()))  # the test layout, at high resolution
    assert test["images"].shape == (1, 4, 3, cfg.hr_size[1], cfg.hr_size[0])
    assert test["depth"].shape[-1] == cfg.hr_size[0]
    assert test["light"].item() == -1


def test_pseudo_label_depth_source(tiny_synthetic, tmp_path):
    root, cfg = tiny_synthetic
    scene = parse_dtu_training_scan(root, 1, lights=[0])
    label = np.zeros((cfg.image_size[1], cfg.image_size[0]), np.float32)
    label[10:20, 5:30] = 612.5
    write_pfm(pseudo_label_path(tmp_path, "scan1", 0), label)
    ds = MVSDataset(
        [scene], n_src_views=2, lights=[0], depth_source="pseudo", pseudo_dir=tmp_path, ref_views={"scan1": [0]}
    )
    sample = ds[0]
    assert torch.equal(sample["depth"], torch.from_numpy(label))
    assert sample["depth_mask"].sum() == 250
    ds = MVSDataset(
        [scene], n_src_views=2, lights=[0], depth_source="pseudo", pseudo_dir=tmp_path, ref_views={"scan1": [1]}
    )
    with pytest.raises(MVSFormatError, match="no pseudo depth for scan1 view 1"):
        ds[0]


def test_dataset_argument_errors(tiny_synthetic):
    root, _ = tiny_synthetic
    scene = parse_dtu_training_scan(root, 1, lights=[0])
    with pytest.raises(MVSFormatError, match=r"has 4 source views in pair\.txt, 5 needed"):
        MVSDataset([scene], n_src_views=5, lights=[0])
    with pytest.raises(ValueError, match="depth_source must be"):
        MVSDataset([scene], n_src_views=2, depth_source="lidar")
    with pytest.raises(ValueError, match="none of the lights"):
        MVSDataset([scene], n_src_views=2, lights=[9])


def test_image_of_wrong_size_is_named(tiny_synthetic, tmp_path):
    root, _ = tiny_synthetic
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    bad = copy / "Rectified/scan1_train/rect_002_0_r5000.png"
    write_image(bad, np.zeros((10, 12, 3), np.float32))
    scene = parse_dtu_training_scan(copy, 1, lights=[0])
    ds = MVSDataset([scene], n_src_views=2, lights=[0], ref_views={"scan1": [1]})
    with pytest.raises(MVSFormatError, match="image is 12x10") as info:
        ds[0]
    assert str(bad) in str(info.value)


def test_resize_depth_reads_a_plane_at_the_new_pixel_centres():
    """A slanted plane rendered exactly at 64x48 and at 32x24: halving the fine map gives the coarse map
    (block means, to the depth's curvature within a block), where nearest neighbour reads a pixel a quarter of
    a coarse pixel off; a block across a depth edge gets no depth; other factors stay nearest neighbour."""
    from mvsself.data.transforms import resize_depth

    def plane(width: int, height: int) -> np.ndarray:
        # depth of the plane z = 500 + 0.5 x (camera frame) seen by f = width, centre at (width - 1) / 2
        u, v = np.meshgrid(np.arange(width), np.arange(height))
        x_over_z = (u - (width - 1) / 2) / width
        return (500.0 / (1 - 0.5 * x_over_z) + 0 * v).astype(np.float32)

    fine, coarse = plane(64, 48), plane(32, 24)
    halved = resize_depth(fine, (32, 24))
    assert np.abs(halved - coarse).max() < 0.02 * np.abs(np.diff(coarse, axis=1)).max()
    nearest = fine[1::2, 1::2]
    assert np.abs(nearest - coarse).mean() > 10 * np.abs(halved - coarse).mean()
    edge = fine.copy()
    edge[:, 33:] += 100.0  # a depth step inside the block of columns 32-33
    assert (resize_depth(edge, (32, 24))[:, 16] == 0).all() and (resize_depth(edge, (32, 24))[:, 15] > 0).all()
    assert resize_depth(fine, (48, 36)).shape == (36, 48)


def test_loaders_pin_memory_where_cuda_is_or_as_told(tiny_synthetic):
    root, cfg = tiny_synthetic
    assert _module(root, cfg).train_dataloader().pin_memory == torch.cuda.is_available()
    assert _module(root, cfg, pin_memory=True).val_dataloader().pin_memory
    assert not _module(root, cfg, pin_memory=False).test_dataloader().pin_memory
