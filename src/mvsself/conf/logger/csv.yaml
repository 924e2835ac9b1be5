# The default logger: <run>/logs/<stage>/metrics.csv (stage: unsup, self, sup). TensorBoard: logger=tensorboard.
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.output_dir}
  name: logs
