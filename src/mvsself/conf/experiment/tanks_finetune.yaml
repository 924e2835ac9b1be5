# @package _global_
# Paper Table 7, "Ours (Self-sup. T&T)": start from the DTU self-supervised model and self-train
# on the Tanks and Temples training scenes (no ground truth), then fuse the intermediate set
# (mean f-score 56.54 vs 46.71 without fine-tuning; scored by the T&T server).
#   python run.py experiment=tanks_finetune ckpt=<main run>/checkpoints/iter2.pt
defaults:
  - override /data: tanks
  - override /trainer: gpu
  - override /pseudo: gpu

task: self_train
# ckpt (the start) must come on the command line: a preset cannot make it mandatory (`???` does
# not override config.yaml's null), and self_train without it only warns.

data:
  scenes: {train: training, val: [], test: intermediate}
  # Train at 1/6 of the 1920x1080 frames (same aspect ratio); HRR infers at full size with
  # 2 + log2(6) ~ 5 levels, as 160x128 -> 1600x1200 on DTU.
  image_size: [320, 180]
  batch_size: 16

pseudo:
  rounds: 2
  # fine-tuning: every iteration continues from the DTU model's weights (pseudo=gpu retrains from scratch)
  weights: continue
  # T&T scenes have no common unit: the re-projection error is relative to depth, like eval.consistency.
  consistency:
    r_max: 0.01
    relative: true
  callback:
    labeler:
      inference:
        # HRR without a separate image set: the training images at their own full size.
        image_set: train
        image_size: null
      surface:
        max_distance: null   # r_max is relative here, not a distance

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/tanks_finetune/${now:%Y-%m-%d_%H-%M-%S}
