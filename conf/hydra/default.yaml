# @package hydra
run:
  dir: ${paths.root_dir}/outputs/${task}/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: ${paths.root_dir}/outputs/multirun/${task}/${now:%Y-%m-%d_%H-%M-%S}
  # one folder a job, numbered; its overrides are in <job>/.hydra/overrides.yaml
  subdir: ${hydra.job.num}
job:
  chdir: false
