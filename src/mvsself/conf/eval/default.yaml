# Evaluation of a model: depth metrics on the held-out (val) views, and on the test scans their
# depth maps, fused into one cloud per scan and scored with the DTU protocol when the scan has
# DTU-style ground truth (the built-in synthetic data does).
defaults:
  - /schema/consistency@consistency   # its keys and types: conf/schema.py
  - /schema/label_shift@shift_search
  - _self_

# Levels at test time (null = training levels + log2 of test size / training size).
n_levels: null
# bf16 convolutions where the CPU has native bf16 (auto), fp32 (off) or the model's own (null).
autocast: auto
# Processes loading the test images while the network runs (null: none on the CPU, on a GPU up to 4 of this
# rank's share of the node's cores, models/batch.py::loader_workers). Results do not depend on it.
num_workers: null
# Loaded DTU ground truth kept for the next evaluation of the same scans (the pipeline's later stages), up to
# this many GiB (about 0.3 GiB a DTU scan: points, KD-tree, mask); null: no limit.
gt_cache_gib: 4.0
# Test-time fusion by the consistency filter (recon/filter.py, the pseudo labels' primitive): a depth is kept
# when more than n_min of the other views (n_neighbors null = all, as fusibile and MVSNet count) agree within
# r_max (relative to depth), and is fused as the average of the agreeing depths. The reference's fusibile
# setting: r_max=null disparity_max=0.13 min_confidence=0.8 unique=true (bench/sweep_fusion.py compares them).
consistency:
  r_max: 0.01
  relative: true
  n_min: 2
  n_neighbors: null
  min_confidence: null
  pixel_max: null
  disparity_max: null
  average: true
  unique: false
# Before fusion, move each test scan's depths along the rays by the one shift its photographs agree with best
# (recon/shift.py, the labels' shift of pseudo/shift=photometric, here on the test views' own images, so its
# image_set stays hr): a lean the whole scan shares passes the consistency filter above, not the photographs.
# The depth metrics and maps are of the shifted depths; each scan's shift is test/<scan>/gt_free/shift.
# On by default (docs/results.md "The method's effect by default"); eval.shift=false scores as the paper does.
shift: true
shift_search:
  max_shift: 1.0
  steps: 16
  window: 5
  n_src_views: 4
# DTU protocol: f-score thresholds (scene units; the paper reports 0.5 mm), point reduction, cap.
pcd_thresholds: [0.5, 2.0]
reduce_spacing: 0.2
max_dist: 20.0
# Test images at this (width, height) instead of the data's image_size (null), e.g. [640, 480]
# to test at full size a model trained at 160x120.
image_size: null
# Measures without ground truth on every test scan (eval/gt_free.py): geometric consistency,
# photometric re-projection error over each view's best `photo_sources` sources, and agreement
# of the fused cloud with the object masks where the scan has masks.
photo_sources: 4
# Pictures of each fused cloud seen from these views' cameras (indices into the sorted test views of each
# scan, wrapping around a scan with fewer views).
cloud_views: [0]
cloud_radius: 1
# Tanks and Temples scans with ground truth (data.eval_root): dTau (null = the scene's own).
tanks_threshold: null
# A scene that no training scan resembles, scored at every stage of the pipeline (and every arm of the control)
# beside the test scans: the report's "unseen scene" rows. The configured synthetic data's own generator (its
# rig, sizes and lights) with photographs laid on every surface instead of the noise (data/synthetic/photos/,
# crops of DTU scan 24), rendered anti-aliased (supersample x supersample rays a high-resolution pixel), into a
# folder of its own beside the data's. Only where the data is generated; scans: [] leaves it out.
unseen:
  scans: [11]
  texture_photos: [dtu_scan24_a.jpg, dtu_scan24_b.jpg, dtu_scan24_c.jpg]
  supersample: 2
  root: ${data.root}_unseen
