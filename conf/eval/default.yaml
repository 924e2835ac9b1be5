# Evaluation of a model: depth metrics on the held-out (val) views, and on the test scans their
# depth maps, fused into one cloud per scan and scored with the DTU protocol when the scan has
# DTU-style ground truth (the built-in synthetic data does).
# Levels at test time (null = training levels + log2 of test size / training size).
n_levels: null
# bf16 convolutions where the CPU has native bf16 (auto), fp32 (off) or the model's own (null).
autocast: auto
# Test-time fusion: a depth is kept when > n_min neighbours agree within r_max (relative to depth).
fusion:
  _target_: mvsself.recon.ConsistencyFilter
  r_max: 0.01
  relative: true
  n_min: 2
  n_neighbors: 10
  min_confidence: null
# DTU protocol: f-score thresholds (scene units; the paper reports 0.5 mm), point reduction, cap.
pcd_thresholds: [0.5, 2.0]
reduce_spacing: 0.2
max_dist: 20.0
