# The unsupervised image-synthesis loss l_syn (paper eq. 4); its terms arrive with the
# unsupervised-initialisation stage (issue 4), which task=train_unsup will run.
name: unsupervised
