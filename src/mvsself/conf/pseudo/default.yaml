# Pseudo labels and iterative self-training (paper Algorithm 1). Sweep the filter from the
# command line: `python run.py -m pseudo.consistency.r_max=1,2 pseudo.consistency.n_min=1,2`.
# Keys and types: the schema conf/schema.py::PseudoSchema (a typo'd key fails at start-up, naming it).
defaults:
  - /schema/pseudo@_here_
  - _self_
  # How the filtered depths become labels: mesh (the paper's), consistency (no mesh) or soft (with a spread),
  # conf/pseudo/labels/. Compare them: python run.py -m pseudo/labels=mesh,consistency,soft
  - labels: mesh
  # Whether each scene's labels are moved by the depth shift its photographs prefer (conf/pseudo/shift/):
  # photometric (the default: a lean the labels inherit is taken out, docs/results.md "The method's effect by
  # default") or none (the paper's labels as made). python run.py pseudo/shift=none
  - shift: photometric
  # Whether each label the photographs contradict is dropped (conf/pseudo/check/): photometric (the default since
  # 2026-12-24: docs/results.md, "Labels the photographs contradict") or none (every label kept, the paper's).
  # python run.py pseudo/check=none
  - check: photometric

# Outer iterations T, each `epochs_per_round` epochs of `batches_per_epoch` batches (null = all).
# Rounds need a length: from the same seed-3 labels, 80 steps left the held-out error at 7.35 mm
# (worse than the 6.47 mm it started from), 160 steps brought it to 4.70.
rounds: 2
epochs_per_round: 1
batches_per_epoch: 120
# Each outer iteration trains with a fresh optimiser and learning-rate schedule, from: continue (the
# previous iteration's weights), restart (the unsupervised weights) or scratch (a new random
# initialisation, as the reference retrains every iteration; it needs long rounds: 300 steps from scratch
# at 1e-3 converged in 2 of 4 fits here, on labels and on ground truth alike, docs/results.md).
weights: continue
# Loss on the labels: l1 (paper eq. 1) or smooth_l1 (the reference code's, beta 1 scene unit); for labels
# with a spread also weighted_l1 or gaussian_nll (losses/pseudo.py), whose per-pixel scale is at least
# min_spread (scene units: a quarter of the default r_max).
loss: l1
min_spread: 0.5
# Learning rate of the self-training (null: optim's). Fine-tuning short CPU rounds at 1e-3 made the
# held-out error swing between 4.6 and 12.0 mm across seeds after 100 steps; 2.5e-4: 4.3 and 5.3.
lr: 2.5e-4
# The unsupervised loss (conf/loss) beside the labels while self-training, with this weight, on the pixels
# without a label at each level (where: unlabelled) or on every pixel (all). 0: labels only, the paper's.
# The weight's unit: interval (multiplied by the scene's depth interval, so that it balances the labels' L1, a
# length, alike in a scene of any size) or scene (as given). On the built-in data (depth interval 3.286 mm) the
# synthesis gradient on the pixels without a label is about 1/115 of the labels' L1 (bench/loss_balance.py):
# 30.4 intervals = 100 mm give the two about the same pull. On since 2026-12-24 with the labels kept where the
# fusion has depths (pseudo.labels.support_px): docs/results.md, "Labels where the fusion has depths".
synthesis:
  weight: 30.4
  where: unlabelled
  unit: interval
# Filtering (recon/filter.py): keep a depth seen consistently (depth re-projection error <= r_max: in `unit`,
# or a fraction of the depth with relative: true) by more than n_min neighbour views
# (callback.labeler.consistency: null = filtering off).
consistency:
  r_max: 2.0
  relative: false
  # r_max's unit: scene (the data's own units, mm on DTU) or interval (the scene's depth interval: the median
  # depth_interval of its cam files, for scenes in any units, e.g. structure from motion's; docs/method.md)
  unit: scene
  n_min: 2
  n_neighbors: 10
  min_confidence: null
  pixel_max: null
  disparity_max: null
  average: true
  unique: false
# Values that change round by round, one per round, for the labeler's parts (inference, consistency, fusion,
# surface, labels); the others keep the values above. KD-MVS tightens its checks so:
#   python run.py '+pseudo.per_round={consistency: {r_max: [2.0, 1.0]}}'
per_round: {}

callback:
  root: ${paths.output_dir}/pseudo
  checkpoint_dir: ${paths.output_dir}/checkpoints
  rounds: ${pseudo.rounds}
  epochs_per_round: ${pseudo.epochs_per_round}
  weights: ${pseudo.weights}
  progress: true
  labeler:
    label_thresholds: ${depth_thresholds}
    label_thresholds_unit: ${depth_thresholds_unit}
    labels: ${pseudo.labels}
    per_round: ${pseudo.per_round}
    shift: ${pseudo.shift}
    check: ${pseudo.check}
    # HRR: the high-resolution images with more levels (n_levels null = training levels +
    # log2 of the size ratio). LRI ablation: image_set=train.
    inference:
      image_set: hr
      image_size: null
      n_levels: null
      n_src_views: 2
      light: null
      # bf16 convolutions where the CPU has native bf16 (3x faster HRR); off: fp32, null: the model's
      autocast: auto
      # processes loading the images while the network runs (null: none on the CPU, on a GPU up to 4 of this
      # rank's share of the node's cores, models/batch.py::loader_workers); the labels do not depend on it
      num_workers: null
    consistency: ${pseudo.consistency}
    fusion:
      knn: 20
      voxel_size: null
      unit: scene  # voxel_size's: scene or interval (the scene's depth interval)
    # MLF: Screened Poisson on the fused points, rendered into every view (null = labels are
    # the filtered depths themselves).
    surface:
      depth: 8   # octree depth; the reference used 11-12 on DTU (see the dtu presets)
      density_quantile: 0.05
      scale: 1.1
      point_weight: 4.0
      samples_per_node: 1.5
      linear_fit: false
      min_points: 100
      # remove the surface farther than this from every fused point (scene units; null: off, as the paper):
      # the sheets Poisson stretches over holes. On seed-2 round-1 labels it halved their mean error (7.50 ->
      # 3.82 mm) but cut coverage 86 -> 76 %, and the next model's held-out error was worse in both seeds tried
      # (7.48 -> 8.72, 5.76 -> 6.52 mm). Scenes without metric units need a value of their own.
      max_distance: null
      unit: scene  # max_distance's: scene or interval (the scene's depth interval); the other values are relative
      # Open3D's multi-threaded Poisson builds a slightly different mesh every run; one thread makes
      # the labels (and so the whole pipeline) reproducible. -1: every core, faster, not reproducible.
      n_threads: 1
