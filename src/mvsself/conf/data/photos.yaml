# Your own photographs, imported into the MVSNet test layout by task=sfm or task=import_colmap
# (<photos.out>/<photos.scene>/{cams,images,pair.txt}; conf/photos/default.yaml). No ground truth: every split
# is the one scene, trained without labels and scored by the measures that need none.
defaults:
  - base/loading@_here_
  - _self_

_target_: mvsself.data.FolderDataModule
root: ${photos.out}
scenes: {train: ["${photos.scene}"], val: ["${photos.scene}"], test: ["${photos.scene}"]}
layout: {}
intrinsics_size: null
lights: {train: [-1], val: [-1], test: [-1]}
depth_source: {train: none, val: none, test: none}
# the training size: 160x120 for 4:3 photographs (the import keeps their aspect; give e.g. [192,108] for 16:9)
image_size: [160, 120]
