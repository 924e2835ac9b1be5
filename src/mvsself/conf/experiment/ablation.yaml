# @package _global_
# Paper Table 5 (DTU): what each part of the pseudo labels contributes. One multirun of
# LRI/HRR x Filtering on/off x MLF on/off (8 jobs; the paper's four rows are the filtered half),
# each self-training T=2 rounds from the same unsupervised model:
#   python run.py -m experiment=ablation ckpt=<main run>/checkpoints/unsup_final.pt
#   python run.py task=summary summary.dir=outputs/experiment/ablation/<time>
# The axes are the option groups in experiment/ablation/ (inference, filtering, mlf).
defaults:
  - override /data: dtu
  - override /trainer: gpu
  - override /pseudo: gpu

task: self_train
# ckpt (the start) must come on the command line: a preset cannot make it mandatory (`???` does
# not override config.yaml's null), and self_train without it only warns.

data:
  batch_size: 16
  test_root: ${paths.data_dir}/dtu_test
  eval_root: ${paths.data_dir}/dtu_eval

pseudo:
  rounds: 2

eval:
  consistency:
    min_confidence: 0.8

hydra:
  sweep:
    dir: ${paths.root_dir}/outputs/experiment/ablation/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      +experiment/ablation/inference: lri,hrr
      +experiment/ablation/filtering: on,off
      +experiment/ablation/mlf: on,off
