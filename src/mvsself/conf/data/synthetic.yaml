# The built-in synthetic data: DTU-layout scenes generated into `root` on first use
# (`python run.py task=generate data.root=DIR` writes them explicitly).
defaults:
  - base/loading@_here_
  - /schema/generator@generator   # the generator's keys and types: conf/schema.py
  - _self_

_target_: mvsself.data.SyntheticDataModule
root: ${paths.data_dir}/synthetic
generator:
  seed: 0
  train_scans: [1, 2, 3]
  val_scans: [4]
  test_scans: [5]
  n_views: 25
  image_size: [128, 96]    # training resolution (width, height); 160x128 in the paper (docs/results.md: time against size)
  hr_factor: 2             # high-resolution images for HRR: 256x192
  supersample: 1
  n_lights: 7
  test_light: 3
  n_pair_sources: 10
  fov_deg: 35.0
  distance: 600.0
  elevation_deg: [30.0, 65.0]
  azimuth_span_deg: 100.0
  position_jitter: 0.03
  ground_size: 500.0
  ground_thickness: 10.0
  object_radius: 170.0
  n_objects: [3, 5]
  object_size: [40.0, 100.0]
  max_height: 150.0
  texture_scale: [4.0, 16.0]
  weak_texture_fraction: 0.25
  weak_contrast: 0.03
  specular: 0.35
  noise_std: 0.01
  gt_point_spacing: 1.0
  obs_mask_resolution: 4.0
  # photographs as every surface's texture instead of the noise (files, or names in data/synthetic/photos/;
  # eval.unseen's scene uses them) and the world units a photograph's pixel covers
  texture_photos: []
  photo_texture_scale: [0.6, 1.5]
# Per split: lights (null = every light the data has) and the depth label (source views: base/loading).
# Ground truth on val/test is only ever used for metrics, never for training.
lights: {train: null, val: ["${data.generator.test_light}"], test: ["${data.generator.test_light}"]}
depth_source: {train: none, val: gt, test: gt}
