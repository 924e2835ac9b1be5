# @package _global_
# CPU stand-in for experiment=iterations: the synthetic pipeline with 4 outer iterations
# (init, iter1..iter4 in report.md); about 45 minutes on 2 cores (fp32).
#   python run.py experiment=iterations_cpu
defaults:
  - override /data: synthetic
  - override /trainer: cpu
  - override /pseudo: default

task: pipeline

pseudo:
  rounds: 4

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/iterations_cpu/${now:%Y-%m-%d_%H-%M-%S}
