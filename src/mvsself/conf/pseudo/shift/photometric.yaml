# @package pseudo
# Each scene's labels moved along the cameras' optical axes by the one shift its photographs agree with best
# (recon/shift.py): a lean that every view shares passes the consistency filter, not the photographs. Each
# value below is in the data's own units (the cam files' depth interval, pixels), so it holds for DTU, Tanks
# and Temples and the synthetic data alike. Keys and types: conf/schema.py::LabelShiftSchema.
defaults:
  - /schema/label_shift@shift
  - _self_

shift:
  # the search, +-max_shift depth intervals (DTU's cam files: 2.5 mm, the synthetic data's: 3.3) in 2 * steps + 1 shifts;
  # the labels of the 450-step initialisations of seeds 1-3 took shifts of -0.6 to +0.8 mm
  max_shift: 1.0
  steps: 16
  # ZNCC patches (pixels of image_set's images) between each labelled pixel and its best n_src_views sources
  window: 5
  n_src_views: 4
  # the images the labels were inferred from (HRR: the high-resolution ones; experiment=scan24_cpu, whose
  # photographs have no second set: the training ones). At the training size the truth itself came out up to
  # 0.5 mm off on the synthetic data, at the HRR size within 0.1 mm. The cost is pixels x shifts x sources: a
  # 25-view scene at 256x192 takes about 20 s on one CPU thread, DTU's 49 views at 1600x1200 about 80 times
  # that (a GPU, or image_set: train)
  image_set: ${pseudo.callback.labeler.inference.image_set}
