# @package pseudo
# The paper's labels (MLF, sec. 3.3): the filtered depths fused, meshed by Screened Poisson (callback.labeler.surface)
# and ray-cast into every view. Keys and types: conf/schema.py::MeshLabelsSchema.
defaults:
  - /schema/mesh_labels@labels
  - _self_

labels:
  # a spread per label, for the weighted_l1 or gaussian_nll losses: the filtered depth's spread and the mesh's
  # distance from it where a filtered depth lies under the label, unchecked_spread (scene units) elsewhere
  spread: false
  unchecked_spread: null
  # no label within this many pixels of the label's own depth edges (a neighbour more than 2 % of the depth nearer
  # or farther, or without a label): the mesh blends an occlusion's two sides there, and the labels' error at the
  # truth's edges is 7 times their error inside (docs/results.md, "The method's effect by default"); null: off
  edge_margin: null
  # no label farther than this many pixels (at the label's size) from a pixel of the view's own filtered depths:
  # Poisson spans the smoothest surface over a hole, and on a convex object that lies inside the object, behind
  # the truth (docs/results.md, "Where the objects' lean comes from"). 1 since 2026-12-24, with the synthesis
  # loss on the pixels it leaves (pseudo.synthesis): docs/results.md, "Labels where the fusion has depths";
  # null: the paper's labels
  support_px: 1
