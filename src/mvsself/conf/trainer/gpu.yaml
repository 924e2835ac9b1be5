defaults:
  - base/lightning@_here_
  - _self_

accelerator: gpu
# The reference schedule: 40 epochs (the optimiser config halves the lr at 10, 12, 14, 20).
max_epochs: 40
log_every_n_steps: 50
# cuDNN picks its fastest convolution algorithms for the training sizes, which stay fixed (160x128 crops).
# Convolutions may use TF32 (PyTorch's default torch.backends.cudnn.allow_tf32); the geometry's matrix
# products never do (mvsself.geometry.precision).
benchmark: true
