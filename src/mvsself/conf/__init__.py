"""The config tree (Hydra, ``pkg://mvsself.conf``); importing it registers the schemas (:mod:`.schema`) that
the YAML files' defaults lists name, so the compose API finds them as ``@hydra.main`` does."""

from mvsself.conf.schema import register_schemas

register_schemas()
