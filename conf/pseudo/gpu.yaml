# GPU-sized self-training (DTU scale): `pseudo=gpu trainer=gpu data=dtu`. The reference trained
# 40 epochs; here every outer iteration trains 10 full epochs at the optimiser's own learning rate,
# and the pseudo labels come from 4 source views with the reference's Poisson octree depth.
defaults:
  - default
  - _self_

rounds: 2
epochs_per_round: 10
batches_per_epoch: null
lr: null

callback:
  labeler:
    inference:
      n_src_views: 4
      autocast: null
    surface:
      depth: 11
      # every core: single-threaded Poisson at depth 11 takes minutes a scan (not bit-reproducible)
      n_threads: -1
