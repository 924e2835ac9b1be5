# @package _global_
# Paper Table 4 (DTU): probability-based synthesis vs depth warping for the unsupervised
# initialisation (0.567 vs 0.610 mm overall). One multirun, one job per synthesis:
#   python run.py -m experiment=synthesis
#   python run.py task=summary summary.dir=outputs/experiment/synthesis/<time>
# Each job reports held-out depth metrics; the point-cloud scores of the table come from
# `task=eval ckpt=<job>/checkpoints/unsup_final.pt` on each job (docs/results.md).
defaults:
  - override /data: dtu
  - override /trainer: gpu

task: train_unsup

data:
  batch_size: 16
  test_root: ${paths.data_dir}/dtu_test   # for the follow-up task=eval, as in experiment=main
  eval_root: ${paths.data_dir}/dtu_eval

eval:
  consistency:
    min_confidence: 0.8

hydra:
  sweep:
    dir: ${paths.root_dir}/outputs/experiment/synthesis/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      loss.synthesis: probability,depth
