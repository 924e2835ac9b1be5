# @package _global_
# The whole self-supervised pipeline on real photographs: DTU scan 24 (49 views, exact
# calibration, no ground truth; ../shared/data/dtu_real). Training at 160x120, HRR pseudo labels
# at 640x480 with 4 levels, evaluation at 640x480. Without ground truth the report scores each
# stage with eval/gt_free.py: geometric consistency, photometric re-projection error and the
# fused cloud against the object masks, with pictures of depth maps and fused clouds.
#   python run.py experiment=scan24_cpu        (about 25 minutes on 2 CPU cores)
defaults:
  - override /data: dtu_scan24

task: pipeline
trainer:
  max_steps: 400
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
        image_size: [640, 480]
      fusion:
        # 49 views at 640x480 give ~10 M consistent points; 1 mm cells keep the object's detail
        # (0.5 mm per pixel at 640x480) and make normals and Poisson ~10x cheaper.
        voxel_size: 1.0
      surface:
        depth: 9
eval:
  image_size: [640, 480]
  cloud_views: [0, 24]

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/scan24_cpu/${now:%Y-%m-%d_%H-%M-%S}
