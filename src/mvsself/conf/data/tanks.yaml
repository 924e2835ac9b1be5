# Tanks and Temples as preprocessed by MVSNet ({scene}/cams, {scene}/images, {scene}/pair.txt).
# A split names a set (intermediate, advanced, training) or lists scenes.
defaults:
  - base/loading@_here_
  - _self_

_target_: mvsself.data.TanksDataModule
root: ${paths.data_dir}/tankandtemples
scenes: {train: [], val: [], test: intermediate}
# The official ground truth of the training scenes ({scene}/{scene}.ply, .json, _trans.txt), if any.
eval_root: null
layout: {}
intrinsics_size: null
lights: {train: [-1], val: [-1], test: [-1]}
depth_source: {train: none, val: none, test: none}
num_workers: 2
