# @package _global_
# Filtering on: the pseudo config's consistency filter (pseudo.consistency) as it is.
