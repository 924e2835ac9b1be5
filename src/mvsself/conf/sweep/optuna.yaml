# @package _global_
# An optimising search of the pseudo-label filter (needs the sweep extra: pip install -e '.[sweep]'):
#   python run.py -m sweep=optuna                         # 12 pipelines, TPE, minimising the last cloud's overall
#   python run.py -m sweep=optuna hydra.sweeper.n_trials=4 optimized_metric=iter2/depth/abs_err
# Each job returns optimized_metric; then `python run.py task=summary summary.dir=<the multirun folder>`.
defaults:
  - override /hydra/sweeper: optuna

optimized_metric: iter${pseudo.rounds}/pcd/overall

hydra:
  sweeper:
    direction: minimize
    n_trials: 12
    n_jobs: 1
    sampler:
      seed: ${seed}
    params:
      pseudo.consistency.r_max: interval(0.5, 4.0)
      pseudo.consistency.n_min: range(1, 4)
