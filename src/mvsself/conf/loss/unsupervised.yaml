# The unsupervised image-synthesis loss l_syn = a1 l_g + a2 l_ssim + a3 l_p + a4 l_s (paper eq. 4).
_target_: mvsself.losses.SynthesisLoss
weights:
  gradient: 1.0     # a1: L1 of image gradients
  ssim: 1.0         # a2: 1 - SSIM (3x3)
  # a3: VGG16 perceptual term (layers 3, 8, 15, 22). It needs ImageNet weights from a local
  # file (loss.vgg_weights=/path/vgg16-397923af.pth); 0 = off. Nothing is downloaded.
  perceptual: 0.0
  smoothness: 0.1   # a4: edge-aware smoothness of mean-normalised inverse depth
# probability (paper eq. 3) | depth (the ablation: warp by the regressed depth)
synthesis: probability
# a pixel counts when this share of its probability projects inside the source image
min_valid_mass: 0.95
# per-pixel best-k source views against occlusion (null = average all sources, as the paper)
best_k: null
vgg_weights: null
