# @package _global_
# Paper Tables 1-3 (DTU): unsupervised initialisation, then T=2 outer iterations of pseudo labels
# (HRR + Filtering + MLF) and self-training; every stage's model is evaluated (init: 0.567 mm
# overall, iter2: 0.308 / 0.418 / 0.363 mm, f-score 88.42 %). report.md is the result.
#   python run.py experiment=main
defaults:
  - override /data: dtu
  - override /trainer: gpu
  - override /pseudo: gpu   # the reference's rounds: 40 epochs from scratch, smooth L1, Poisson depth 11

task: pipeline

data:
  batch_size: 16   # the reference training's batch (dtu.yaml's 1 is sized for CPUs)
  # Scored like the paper: MVSNet's DTU test set at 1600x1200 (test layout), DTU's official
  # point clouds and observability masks ("SampleSet/MVS Data": Points/stl, ObsMask).
  test_root: ${paths.data_dir}/dtu_test
  eval_root: ${paths.data_dir}/dtu_eval

pseudo:
  rounds: 2   # the paper's best iteration (Table 6); experiment=iterations runs 4

eval:
  # the reference's test-time fusion (fusibile, as CVP-MVSNet's eval scripts call it): probability >= 0.8,
  # disparity within 0.13 px in >= 3 of all views, consistent matches averaged, each pixel used once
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
    dir: ${paths.root_dir}/outputs/experiment/main/${now:%Y-%m-%d_%H-%M-%S}
