# @package _global_
# CPU stand-in for experiment=tanks_finetune: fine-tune a model without labels on scenes it has
# not seen. Start from experiment=main_cpu's iter2.pt and self-train (2 rounds of 120 steps) on a
# second synthetic dataset with other scenes (another seed, more and shinier objects); its held-out
# views have ground truth, so the gain is measured (compare with task=eval of the start model).
# fp32; not timed as a whole (the data is generated once on first use).
#   python run.py experiment=tanks_finetune_cpu ckpt=<main_cpu run>/checkpoints/iter2.pt
defaults:
  - override /data: synthetic
  - override /trainer: cpu
  - override /pseudo: default

task: self_train
# ckpt (the start) must come on the command line: a preset cannot make it mandatory (`???` does
# not override config.yaml's null), and self_train without it only warns.

data:
  root: ${paths.data_dir}/synthetic_finetune   # its own folder: the generator never overwrites other data
  generator:
    seed: 1
    n_objects: [5, 8]
    specular: 0.6

pseudo:
  rounds: 2

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/tanks_finetune_cpu/${now:%Y-%m-%d_%H-%M-%S}
