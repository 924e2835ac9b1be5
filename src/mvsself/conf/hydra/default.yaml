# @package hydra
run:
  dir: ${paths.root_dir}/outputs/${task}/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: ${paths.root_dir}/outputs/multirun/${task}/${now:%Y-%m-%d_%H-%M-%S}
  # one folder a job, numbered; its overrides are in <job>/.hydra/overrides.yaml
  subdir: ${hydra.job.num}
job:
  # the log file is <run>/mvsself.log whichever way the command was started
  name: mvsself
  chdir: false
