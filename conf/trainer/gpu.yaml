_target_: lightning.Trainer
accelerator: gpu
devices: 1
max_epochs: 1
default_root_dir: ${paths.output_dir}
log_every_n_steps: 50
deterministic: false
