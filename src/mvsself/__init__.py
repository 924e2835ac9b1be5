"""mvsself: self-supervised multi-view stereo with a CVP-MVSNet backbone."""

__version__ = "0.2.0"
