# @package _global_
# LRI: pseudo labels inferred from the training-resolution images with the training levels.
pseudo:
  callback:
    labeler:
      inference:
        image_set: train
