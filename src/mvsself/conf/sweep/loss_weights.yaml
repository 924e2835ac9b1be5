# @package _global_
# Weights of the unsupervised loss: `python run.py -m task=train_unsup sweep=loss_weights`.
hydra:
  sweeper:
    params:
      loss.weights.ssim: 0.5,1,2
      loss.weights.smoothness: 0.01,0.1,0.3
