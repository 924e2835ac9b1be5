# The reference training: Adam, lr 1e-3, halved at epochs 10, 12, 14 and 20.
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-3
scheduler:
  _target_: torch.optim.lr_scheduler.MultiStepLR
  _partial_: true
  milestones: [10, 12, 14, 20]
  gamma: 0.5
