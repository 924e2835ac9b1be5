# @package _global_
# Filtering off: every inferred depth is kept.
pseudo:
  callback:
    labeler:
      consistency: null
