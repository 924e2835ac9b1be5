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

callback:
  labeler:
    inference:
      n_src_views: 4
      autocast: null
    filter:
      # reference fusion (fusibile): probability >= 0.8, >= 3 consistent views counted among all views,
      # the consistent matches averaged; the consistency test stays the paper's r_max (scene units)
      min_confidence: 0.8
      n_neighbors: null
      average: true
    surface:
      depth: 11   # reference: Screened Poisson at octree depth 11
      # every core: single-threaded Poisson at depth 11 takes minutes a scan (not bit-reproducible)
      n_threads: -1
