# @package _global_
# The pseudo-label filter: `python run.py -m sweep=filter` runs one pipeline per (r_max, n_min)
# pair; then `python run.py task=summary summary.dir=<the multirun folder>` tabulates them.
hydra:
  sweeper:
    params:
      pseudo.consistency.r_max: 1,2,4
      pseudo.consistency.n_min: 1,2,3
