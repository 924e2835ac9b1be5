# What every trainer config shares (each takes it with `defaults: [base/lightning@_here_]`).
_target_: lightning.Trainer
devices: 1
default_root_dir: ${paths.output_dir}
deterministic: false
