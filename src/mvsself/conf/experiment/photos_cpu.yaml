# @package _global_
# The whole self-supervised pipeline on your own photographs, about 50 of them on 2 CPU cores: first
#   python run.py task=sfm photos.images=FOLDER photos.scene=NAME photos.max_side=640
# (structure from motion and the import, into data/photos/NAME), then
#   python run.py experiment=photos_cpu photos.scene=NAME [ckpt=<a model to start from>]
# 300 unsupervised steps at 160x120 (or from ckpt), 2 rounds of HRR pseudo labels at 320x240 (3 levels) and 100
# self-training steps each, evaluation at 320x240: report.md with the measures that need no ground truth, each
# stage's fused cloud (eval/<stage>/NAME.ply) and pictures. The settings of experiment=scan24_cpu, whose
# photographs (DTU scan 24, 49 at 640x480) this was measured on (docs/results.md, "Your own photographs"), with
# every length in the scene's depth intervals (the cam files' plane step), since structure from motion has no
# unit: the values below are scan24_cpu's millimetres over DTU's 2.5 mm interval.
defaults:
  - override /data: photos

task: pipeline
# the depth metrics' thresholds (of the labels' quality, where a scene has true depths) in depth intervals
depth_thresholds: [0.8, 1.6, 3.2]
depth_thresholds_unit: interval
trainer:
  max_steps: 300
  val_check_interval: 100
  limit_val_batches: 8
pseudo:
  rounds: 2
  batches_per_epoch: 100
  consistency:
    r_max: 0.8      # 2 mm on DTU
    unit: interval
  labels:
    unit: interval  # unchecked_spread's (mesh labels with a spread)
  callback:
    labeler:
      inference:
        image_set: train
        image_size: [320, 240]
      fusion:
        voxel_size: 0.4   # 1 mm on DTU
        unit: interval
      surface:
        depth: 9
        unit: interval  # max_distance's (off by default)
eval:
  image_size: [320, 240]
  cloud_views: [0]

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/photos_cpu/${photos.scene}/${now:%Y-%m-%d_%H-%M-%S}
