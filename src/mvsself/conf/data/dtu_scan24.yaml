# Real DTU scan 24 (49 photographs at 640x480, exact calibration, no ground truth).
defaults:
  - base/loading@_here_
  - _self_

_target_: mvsself.data.FolderDataModule
root: ${paths.shared_dir}/data/dtu_real
scenes: {train: [scan24], val: [scan24], test: [scan24]}
layout: {}
intrinsics_size: null
lights: {train: [-1], val: [-1], test: [-1]}
depth_source: {train: none, val: none, test: none}
image_size: [160, 120]
