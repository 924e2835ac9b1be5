# @package _global_
# Beyond the paper: KD-MVS's pseudo labels (Ding et al., ECCV 2022; megvii-research/KD-MVS) in this loop
# on DTU. No mesh: each view's depths checked across views, kept with the spread of the agreeing views'
# depths (soft labels), a student trained on them from scratch every round. KD-MVS reports 0.327 mm
# overall on DTU (paper); 0.340 mm from its released model. Every value below names its source in that
# repository; where this loop differs from it, the comment says how.
#   python run.py experiment=kd_mvs_like
defaults:
  - override /data: dtu
  - override /trainer: gpu
  - override /pseudo: gpu
  - override /pseudo/labels: soft

task: pipeline

data:
  batch_size: 16   # this project's DTU batch (experiment=main); KD-MVS: 1 per GPU on 8 GPUs
  n_src_views: {train: 4, val: 4, test: 4}   # scripts/run_train_kd.sh: 5 views (the reference and 4 sources)
  test_root: ${paths.data_dir}/dtu_test
  eval_root: ${paths.data_dir}/dtu_eval

pseudo:
  # README: "2~3 or more rounds of KD-training with different thresholds"; the code publishes no per-round
  # values, so the thresholds below hold in every round (set pseudo.per_round to tighten them)
  rounds: 3
  epochs_per_round: 20   # scripts/run_train_kd.sh: 20 epochs
  weights: scratch       # train_kd.py: the student starts from random weights (no --loadckpt)
  lr: 1.0e-3             # train_kd.py's default learning rate, not overridden by the script
  # (scripts/run_train_kd.sh halves it at epochs 6, 8 and 12 after a 500-step warm-up; each round here restarts
  # optim's schedule, which the initialisation shares)
  # KD-MVS matches the student's probability volume to the label Gaussian by a KL divergence
  # (models/module.py); here the depth's Gaussian negative log-likelihood (losses/pseudo.py)
  loss: gaussian_nll
  # KD-MVS's sigma has no floor; 0.5 mm keeps exactly agreeing views from an infinite weight
  min_spread: 0.5
  consistency:
    # tools/normal_check_prob_enc.py: photometric confidence > 0.05, re-projection < 1 px, relative
    # depth difference < 0.005 of the reference depth, in at least 5 of the pair file's sources (10 on DTU);
    # this filter keeps a depth seen by more than n_min views, so n_min 4
    min_confidence: 0.05
    pixel_max: 1.0
    r_max: 0.005
    relative: true
    n_min: 4
    n_neighbors: 10
    average: true   # the same tool: the mean of the reference depth and the agreeing views' depths
    unique: false

eval:
  # scored as experiment=main: the reference's test-time fusion (fusibile)
  consistency:
    r_max: null
    disparity_max: 0.13
    min_confidence: 0.8
    n_min: 2
    n_neighbors: null
    average: true
    unique: true

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/kd_mvs_like/${now:%Y-%m-%d_%H-%M-%S}
