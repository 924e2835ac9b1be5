# @package _global_
# CPU stand-in for experiment=ablation on the synthetic data: the same 8-job grid, each one round
# of pseudo labels + 120 self-training steps from one unsupervised model (fp32; the grid as a whole
# is not timed: a round of main_cpu's is in docs/results.md, "The main job"). The start:
# checkpoints/unsup_final.pt of experiment=main_cpu (or of the probability job of synthesis_cpu).
#   python run.py -m experiment=ablation_cpu ckpt=<main_cpu run>/checkpoints/unsup_final.pt
#   python run.py task=summary summary.dir=outputs/experiment/ablation_cpu/<time>
defaults:
  - override /data: synthetic
  - override /trainer: cpu
  - override /pseudo: default

task: self_train
# ckpt (the start) must come on the command line: a preset cannot make it mandatory (`???` does
# not override config.yaml's null), and self_train without it only warns.

pseudo:
  rounds: 1   # one round keeps the grid in minutes; the label metrics (coverage, abs_err) are round 1's

hydra:
  sweep:
    dir: ${paths.root_dir}/outputs/experiment/ablation_cpu/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      +experiment/ablation/inference: lri,hrr
      +experiment/ablation/filtering: on,off
      +experiment/ablation/mlf: on,off
