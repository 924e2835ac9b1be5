# @package _global_
# MLF on: the pseudo config's Screened Poisson surface, rendered into every view.
