# MVSNet's preprocessed DTU training set (Cameras/, Rectified/, Depths/) under `root`;
# the standard MVSNet split lists ship with the package (mvsnet:train|val|test).
defaults:
  - base/loading@_here_
  - _self_

_target_: mvsself.data.DTUDataModule
root: ${paths.data_dir}/dtu_training
scans: {train: "mvsnet:train", val: "mvsnet:val", test: "mvsnet:test"}
# MVSNet's DTU test set in the test layout (scan*/cams, scan*/images, scan*/pair.txt), if any.
test_root: null
# Where Points/stl and ObsMask/ (DTU's point-cloud ground truth) live, if not under root.
eval_root: null
# Override any file pattern of DTUTrainingLayout / TestLayout, e.g. {image: "..."}.
layout: {}
test_layout: {}
# The image size the camera files' intrinsics were written for, when it differs from the images'.
intrinsics_size: null
lights: {train: [0, 1, 2, 3, 4, 5, 6], val: [3], test: [3]}
depth_source: {train: none, val: gt, test: none}
num_workers: 2
