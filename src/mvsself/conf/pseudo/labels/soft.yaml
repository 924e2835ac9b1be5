# @package pseudo
# Soft labels (KD-MVS's probabilistic ones): the consistency labels, each with the standard deviation of the
# agreeing views' depths, trained as a Gaussian (negative log-likelihood, losses/pseudo.py). A preset chosen
# after this one that sets pseudo.loss (pseudo=gpu: smooth_l1) wins: add pseudo.loss=gaussian_nll there.
defaults:
  - /schema/consistency_labels@labels
  - _self_

labels:
  spread: true
loss: gaussian_nll
