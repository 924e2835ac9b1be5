# @package _global_
# CPU stand-in for experiment=synthesis: two 150-step unsupervised trainings (trainer=cpu) on the
# synthetic data, probability-based synthesis vs depth warping (one job each; each as long as
# experiment=main_cpu's initialisation, docs/results.md "The main job").
#   python run.py -m experiment=synthesis_cpu
#   python run.py task=summary summary.dir=outputs/experiment/synthesis_cpu/<time>
defaults:
  - override /data: synthetic
  - override /trainer: cpu

task: train_unsup

hydra:
  sweep:
    dir: ${paths.root_dir}/outputs/experiment/synthesis_cpu/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      loss.synthesis: probability,depth
