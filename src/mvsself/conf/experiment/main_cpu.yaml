# @package _global_
# CPU stand-in for experiment=main on the built-in synthetic data (the same as `python run.py`):
# 150 unsupervised steps (trainer=cpu), then 2 rounds of pseudo labels (HRR at 256x192) + 120
# self-training steps each, and evaluation of init / iter1 / iter2. Measured on 2-core AMD EPYCs
# (fp32): 18 min 54 s beside other jobs, 14 min 50 s alone (docs/results.md, "The main job").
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
