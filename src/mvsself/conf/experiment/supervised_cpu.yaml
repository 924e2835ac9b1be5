# @package _global_
# CPU stand-in for experiment=supervised: 150 steps (trainer=cpu) on the synthetic data's
# ground-truth depth, the same steps and size as experiment=main_cpu's initialisation (not timed on
# its own). Compare its held-out depth/abs_err with experiment=main_cpu's.
#   python run.py experiment=supervised_cpu
defaults:
  - override /data: synthetic
  - override /trainer: cpu

task: train_sup

data:
  depth_source: {train: gt}

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/supervised_cpu/${now:%Y-%m-%d_%H-%M-%S}
