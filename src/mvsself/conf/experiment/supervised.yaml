# @package _global_
# Paper Tables 3 and 6, "supervised" row (DTU): the same network and schedule trained on
# ground-truth depth, the upper bound (0.296 / 0.406 / 0.351 mm, f-score 88.63 %).
#   python run.py experiment=supervised
defaults:
  - override /data: dtu
  - override /trainer: gpu

task: train_sup

data:
  batch_size: 16
  depth_source: {train: gt}   # MVSNet's Depths/ (the only preset that trains on ground truth)
  test_root: ${paths.data_dir}/dtu_test
  eval_root: ${paths.data_dir}/dtu_eval

eval:
  consistency:
    min_confidence: 0.8

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/supervised/${now:%Y-%m-%d_%H-%M-%S}
