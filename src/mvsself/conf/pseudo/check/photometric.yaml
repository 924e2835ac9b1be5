# @package pseudo
# Each label dropped where the photographs prefer another depth along its ray (recon/photo_check.py): the fusion's
# depths next to an object's silhouette and the rims of its holes pass the consistency filter and lie behind the
# object; the photographs do not agree with them. A label they cannot judge (no texture, no source sees it) stays.
# Lengths in pixels of image_set's images (along the epipolar lines, on average over the sources): what the
# photographs resolve, whatever the scene's units and size. On the built-in data at 256x192 a depth interval moves
# a projection 0.46 pixels (0.23-0.65 over the four best sources; DTU's at 1600x1200 about three times that).
# Keys and types: conf/schema.py::LabelCheckSchema.
defaults:
  - /schema/label_check@check
  - _self_

check:
  # the depths scored around each label: those that move it up to +-search pixels, in 2 * steps + 1
  search: 1.0
  steps: 8
  # dropped where the lowest cost lies more than tolerance pixels from the label and is lower than the label's own
  # by more than min_gap (of 1 - ZNCC)
  tolerance: 0.25
  min_gap: 0.01
  # ZNCC patches (pixels of image_set's images) with the label's best n_src_views sources
  window: 5
  n_src_views: 4
  # the images the labels were inferred from, as the labels' shift
  image_set: ${pseudo.callback.labeler.inference.image_set}
