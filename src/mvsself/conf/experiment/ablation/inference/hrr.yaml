# @package _global_
# HRR: inferred from the high-resolution images with more levels (n_levels null: training levels
# + log2 of the size ratio).
pseudo:
  callback:
    labeler:
      inference:
        image_set: hr
