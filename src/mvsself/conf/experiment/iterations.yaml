# @package _global_
# Paper Table 6 (DTU): the model after each outer iteration, init and 1-4 (0.567, 0.368, 0.363,
# 0.364, 0.365 mm overall). One pipeline with T=4 evaluates every iteration's model, so it gives
# the whole table in report.md; a sweep over pseudo.rounds would retrain the same prefixes.
#   python run.py experiment=iterations
defaults:
  - override /data: dtu
  - override /trainer: gpu
  - override /pseudo: gpu

task: pipeline

data:
  batch_size: 16
  test_root: ${paths.data_dir}/dtu_test
  eval_root: ${paths.data_dir}/dtu_eval

pseudo:
  rounds: 4

eval:
  consistency:
    min_confidence: 0.8

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/iterations/${now:%Y-%m-%d_%H-%M-%S}
