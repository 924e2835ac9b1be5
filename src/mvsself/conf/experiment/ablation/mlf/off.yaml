# @package _global_
# MLF off: the (filtered) depths themselves are the labels.
pseudo:
  callback:
    labeler:
      surface: null
