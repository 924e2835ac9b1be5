# @package _global_
# CPU stand-in for experiment=iterations: the synthetic pipeline with 150 unsupervised steps and 4
# outer iterations of 120 self-training steps each (init, iter1..iter4 in report.md; fp32, not timed
# as a whole: a round and an evaluation of main_cpu's are in docs/results.md, "The main job").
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
