# @package _global_
# The whole self-supervised pipeline on real photographs: DTU scan 24 (49 views, exact
# calibration, object masks, no ground truth; ../shared/data/dtu_real). 300 unsupervised steps at
# 160x120, then 2 rounds of HRR pseudo labels at 320x240 with 3 levels (the photographs resized) +
# 100 self-training steps each, evaluation at 320x240.
# Without ground truth the report scores each stage with eval/gt_free.py: geometric consistency,
# photometric re-projection error and the fused cloud against the object masks, with pictures of
# depth maps and fused clouds.
#   python run.py experiment=scan24_cpu        (23 min 41 s on 2 CPU cores, fp32, before the labels' and the test-time
#   shift were defaults; with them 80 min at one thread beside other jobs: docs/results.md "Real photographs")
# At the photographs' own 640x480 (4 levels) each of the 49 inferences per round and per evaluated
# model has 4x the pixels (6.2 s a view in fp32 on a 2-core CPU, docs/results.md "Speed of the
# network"; the whole run at that size is not timed): add
#   pseudo.callback.labeler.inference.image_size=[640,480] eval.image_size=[640,480]
defaults:
  - override /data: dtu_scan24

task: pipeline
trainer:
  max_steps: 300
  val_check_interval: 100
  # the unsupervised validation loss over 8 of the 49 views is enough to watch training
  limit_val_batches: 8
pseudo:
  rounds: 2
  batches_per_epoch: 100
  callback:
    labeler:
      inference:
        image_set: train
        image_size: [320, 240]
      fusion:
        # 1 mm cells (about a pixel at 320x240) keep the object's detail and make normals and
        # Poisson cheap
        voxel_size: 1.0
      surface:
        depth: 9
eval:
  image_size: [320, 240]
  cloud_views: [0, 24]

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/scan24_cpu/${now:%Y-%m-%d_%H-%M-%S}
