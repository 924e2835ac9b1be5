# @package _global_
# The whole self-supervised pipeline on real photographs: DTU scan 24 (49 views, exact
# calibration, object masks, no ground truth; ../shared/data/dtu_real). Training at 160x120, HRR
# pseudo labels at 320x240 with 3 levels (the photographs resized), evaluation at 320x240.
# Without ground truth the report scores each stage with eval/gt_free.py: geometric consistency,
# photometric re-projection error and the fused cloud against the object masks, with pictures of
# depth maps and fused clouds.
#   python run.py experiment=scan24_cpu        (24 minutes on 2 CPU cores, fp32)
# At the photographs' own 640x480 (4 levels) each of the 49 inferences per round and per evaluated
# model takes ~4x longer (~6 s a view in fp32 here): add
#   pseudo.callback.labeler.inference.image_size=[640,480] eval.image_size=[640,480]   (~50 minutes)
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
