# @package _global_
# Filtering on: the pseudo config's consistency filter (r_max, n_min) as it is.
