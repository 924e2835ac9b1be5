"""Built-in synthetic scenes in the DTU layouts (see ``generator``)."""

from mvsself.data.synthetic.generator import GeneratorConfig, SyntheticWriter, generate_dataset

__all__ = ["GeneratorConfig", "SyntheticWriter", "generate_dataset"]
