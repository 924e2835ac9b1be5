# The LightningModules the tasks train (src/mvsself/systems). Each is built from these nodes and keeps them
# as its hyperparameters, so its Lightning checkpoints load alone:
#   UnsupervisedMVSModule.load_from_checkpoint("<run>/checkpoints/unsup-last.ckpt")
# Another module (a subclass of mvsself.systems.MVSModule) is a config of this group: system=<name>.

# task=train_unsup and the pipeline's initialisation (paper sec. 3.2)
unsupervised:
  _target_: mvsself.systems.UnsupervisedMVSModule
  _recursive_: false  # the module builds its parts from the nodes
  net: ${model}
  loss: ${loss}
  optimizer: ${optim.optimizer}
  scheduler: ${oc.select:optim.scheduler,null}
  depth_thresholds: ${depth_thresholds}
  on_nonfinite: ${on_nonfinite_loss}

# task=self_train (on pseudo labels, paper sec. 3.3) and task=train_sup (on ground truth)
pseudo_supervised:
  _target_: mvsself.systems.PseudoSupervisedMVSModule
  _recursive_: false
  net: ${model}
  loss:
    _target_: mvsself.losses.PseudoDepthLoss
    kind: ${oc.select:pseudo.loss,l1}
    min_spread: ${oc.select:pseudo.min_spread,0.5}
  # the unsupervised loss beside the labels (pseudo.synthesis; built only with a weight above 0)
  synthesis: ${loss}
  synthesis_weight: ${oc.select:pseudo.synthesis.weight,0.0}
  synthesis_where: ${oc.select:pseudo.synthesis.where,unlabelled}
  synthesis_unit: ${oc.select:pseudo.synthesis.unit,scene}
  optimizer: ${optim.optimizer}
  scheduler: ${oc.select:optim.scheduler,null}
  depth_thresholds: ${depth_thresholds}
  on_nonfinite: ${on_nonfinite_loss}
