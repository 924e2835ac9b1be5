# @package _global_
# CPU stand-in for experiment=main on the built-in synthetic data (the same as `python run.py`):
# 300 unsupervised steps, 2 rounds of pseudo labels + 100 self-training steps, evaluation of
# init / iter1 / iter2. About 30 minutes on 2 cores (fp32).
#   python run.py experiment=main_cpu
defaults:
  - override /data: synthetic
  - override /trainer: cpu
  - override /pseudo: default

task: pipeline

pseudo:
  rounds: 2

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/main_cpu/${now:%Y-%m-%d_%H-%M-%S}
