"""Networks: CVP-MVSNet (the backbone) and loading of its checkpoints."""

from mvsself.models.batch import forward_batch
from mvsself.models.checkpoint import (
    extract_state_dict,
    load_reference_checkpoint,
    load_weights,
    read_checkpoint,
    strip_prefix,
)
from mvsself.models.cvp_mvsnet import (
    CVPMVSNet,
    CVPMVSNetOutput,
    expected_depth,
    level_intrinsics,
    photometric_confidence,
    variance_cost,
    variance_cost_pieces,
)

__all__ = [
    "CVPMVSNet",
    "CVPMVSNetOutput",
    "expected_depth",
    "extract_state_dict",
    "forward_batch",
    "level_intrinsics",
    "load_reference_checkpoint",
    "load_weights",
    "photometric_confidence",
    "read_checkpoint",
    "strip_prefix",
    "variance_cost",
    "variance_cost_pieces",
]
