# TensorBoard (pip install 'mvsself[tensorboard]'): the losses, the validation metrics, each validation's
# depth / confidence / error maps (IMAGES tab) and each pseudo-label round's metrics, one run per stage
# (unsup, self, sup). `tensorboard --logdir <run>/tb`. Both loggers: logger=[csv,tensorboard].
tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: ${paths.output_dir}
  name: tb
  default_hp_metric: false
