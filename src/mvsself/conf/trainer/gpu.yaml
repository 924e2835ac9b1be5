_target_: lightning.Trainer
accelerator: gpu
devices: 1
# The reference schedule: 40 epochs (the optimiser config halves the lr at 10, 12, 14, 20).
max_epochs: 40
default_root_dir: ${paths.output_dir}
log_every_n_steps: 50
deterministic: false
