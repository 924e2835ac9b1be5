defaults:
  - base/lightning@_here_
  - _self_

accelerator: gpu
# The reference schedule: 40 epochs (the optimiser config halves the lr at 10, 12, 14, 20).
max_epochs: 40
log_every_n_steps: 50
