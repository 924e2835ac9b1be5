# @package _global_
# CPU stand-in for experiment=supervised: 300 steps on the synthetic data's ground-truth depth;
# about 15 minutes on 2 cores (fp32). Compare its held-out depth/abs_err with experiment=main_cpu's.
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
