# @package pseudo
# Labels without a mesh (KD-MVS's hard labels): each view's depths kept by the cross-view check
# (pseudo.consistency: thresholds and the number of agreeing views) at the training size.
# Keys and types: conf/schema.py::ConsistencyLabelsSchema.
defaults:
  - /schema/consistency_labels@labels
  - _self_

labels:
  spread: false
