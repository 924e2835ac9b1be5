# mvsself: one entry point, `python run.py task=<name>`; every value below can be overridden
# on the command line (e.g. `data.generator.n_views=30 trainer.max_epochs=5`).
defaults:
  - paths: default
  - data: synthetic
  - model: cvp_mvsnet
  - loss: unsupervised
  - optim: adam
  - system: default
  - pseudo: default
  - eval: default
  - photos: default
  - trainer: cpu
  - callbacks: default
  - logger: csv
  - hydra: default
  # this file's own values below, then a preset's and a sweep's over them
  - _self_
  - experiment: null
  - sweep: null

# generate | train_unsup | self_train | pseudo | eval | pipeline | control | summary | sfm | import_colmap
task: pipeline
seed: 1
# A checkpoint to start from or evaluate (task=eval).
ckpt: null
# The metric an optimising sweeper reads from each job (e.g. iter2/pcd/overall; null: none), see conf/sweep/.
optimized_metric: null
# A non-finite training loss: raise (stop, naming the batch) or skip (drop the batch, count it).
on_nonfinite_loss: raise
# Depth-error thresholds of the depth/within_<t> metrics (and of the pseudo labels' quality), in
# depth_thresholds_unit: scene (the data's own units, mm on DTU) or interval (the depth interval of the scenes'
# cam files, for data in any units; docs/method.md, "Conventions").
depth_thresholds: [2.0, 4.0, 8.0]
depth_thresholds_unit: scene
# task=control: from one initialisation, `steps` more unsupervised steps, one label round of `steps` and
# `steps` on the ground truth, each scored (experiment=control_cpu; src/mvsself/tasks/control.py).
control:
  steps: ${pseudo.batches_per_epoch}
  evaluate_init: true
  # some of unsup, labels, truth (null: all); the others' scores from the finished control run compare_with
  arms: null
  compare_with: null
# task=summary: the multirun folder to summarise, which metrics (keys ending so), the heat map's.
summary:
  dir: null
  metrics: [depth/abs_err, depth/within_2, pcd/overall, pcd/fscore, coverage, kept_fraction]
  heatmap: null
