defaults:
  - base/lightning@_here_
  - _self_

accelerator: cpu
# CPU-sized: 150 optimiser steps (batch 1, 128x96, 2 sources, ~1.4 s each on 2 cores) cut the
# held-out depth error of the built-in data ~8x (70.7 mm untrained); at 128x96 it mostly plateaus by then:
# 7.30 mm at 125 steps and 7.48 at 250 (seed 1), 7.46 at 100 and 6.47 at 200 (seed 3); 300 more steps
# took other initialisations' 8.28 / 8.93 mm (seeds 2 / 3) to 8.25 / 6.57 (docs/results.md, "Scratch rounds"). GPU presets train for epochs.
max_steps: 150
max_epochs: -1
val_check_interval: 75
# count val_check_interval across epochs (small datasets have fewer than 50 batches an epoch)
check_val_every_n_epoch: null
log_every_n_steps: 10
