# GPU-sized self-training (DTU scale): `pseudo=gpu trainer=gpu data=dtu`. Where the paper is silent
# this follows the reference code (JiayuYANG/Self-supervised-CVP-MVSNet, self_training/ and fusion/;
# CVP-MVSNet's train.py), each value's source named beside it.
defaults:
  - default
  - _self_

rounds: 2
# reference: every outer iteration is a full training run, 40 epochs at lr 1e-3 halved at epochs
# 10, 12, 14 and 20 (optim/adam.yaml's schedule, restarted each iteration), from random weights
epochs_per_round: 40
batches_per_epoch: null
lr: null
weights: scratch
# reference train.py: smooth L1 on the labels
loss: smooth_l1

consistency:
  # reference fusion (fusibile): probability >= 0.8, >= 3 consistent views counted among all views,
  # the consistent matches averaged; the consistency test stays the paper's r_max (scene units)
  min_confidence: 0.8
  n_neighbors: null
  average: true

callback:
  labeler:
    inference:
      n_src_views: 4
      autocast: null
    fusion:
      # Average the fused points per 0.2 mm voxel (DTU units are mm): the point density DTU's evaluation
      # reduces every cloud to (BaseEvalMain_web.m, dst = 0.2), and no coarser than the cells of octree
      # depth 11 below (a DTU scan's cloud spans 400-600 mm: 0.2-0.3 mm cells at 2^11 a side);
      # a synthetic 49-view 1280x1024 scan with ground-truth depths: 54 M points (every pixel with a depth,
      # voxel_size null), 6.4 M in 0.2 mm voxels (docs/results.md, "DTU size on CPU"). The reference fused
      # with fusibile, each pixel used once (consistency.unique: true here, the other bound: one point per kept
      # pixel that no earlier view claimed).
      voxel_size: 0.2
    surface:
      depth: 11   # reference: Screened Poisson at octree depth 11
      # this rank's share of the node's cores (dist.cpus_per_rank: affinity / ranks on the node): every
      # rank surfaces its own scenes at once; single-threaded Poisson at depth 11 takes minutes a scan
      # (multi-threaded is not bit-reproducible)
      n_threads: per_rank
