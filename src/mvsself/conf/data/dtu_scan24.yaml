# Real DTU scan 24 (49 photographs at 640x480, exact calibration, no ground truth).
_target_: mvsself.data.FolderDataModule
root: ${paths.shared_dir}/data/dtu_real
scenes: {train: [scan24], val: [scan24], test: [scan24]}
layout: {}
intrinsics_size: null
n_src_views: {train: 2, val: 2, test: 4}
lights: {train: [-1], val: [-1], test: [-1]}
depth_source: {train: none, val: none, test: none}
image_size: [160, 120]
image_set: train
pseudo_dir: null
batch_size: 1
num_workers: 0
