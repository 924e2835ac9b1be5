# placeholder until the backbone lands
_target_: mvsself.models.CVPMVSNet
