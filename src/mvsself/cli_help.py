"""``--help`` in one pass over the config sources.

Hydra's app help lists every config group with its options, asking its loader once per group, and every ask
deep-copies the whole config repository with the ConfigStore: about 160 copies and seconds for this package's
groups. :func:`fast_group_listing` lists them once; the rest of the help (the template, the composition with the
user's overrides and their errors, the printed config) stays Hydra's.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Callable, Iterator, Sequence

from hydra.core.hydra_config import HydraConfig
from hydra.core.object_type import ObjectType
from hydra.plugins.config_source import ConfigSource

HELP_FLAGS = frozenset({"--help", "-h"})


def list_group_options(sources: Sequence[ConfigSource]) -> dict[str, list[str]]:
    """Every config group the sources hold (nested ones as ``a/b``), each with its sorted config names: what
    Hydra's help lists, read from each source once a group instead of from a fresh copy of the repository."""

    def options(group: str, kind: ObjectType) -> list[str]:
        found: set[str] = set()
        for source in sources:
            if source.is_group(config_path=group):
                found.update(source.list(config_path=group, results_filter=kind))
        return sorted(found)

    groups: dict[str, list[str]] = {}

    def walk(parent: str) -> None:
        for child in options(parent, ObjectType.GROUP):
            group = f"{parent}/{child}" if parent else child
            configs = options(group, ObjectType.CONFIG)
            if configs:
                groups[group] = configs
            walk(group)

    walk("")
    return groups


def format_group_options(groups: dict[str, list[str]], predicate: Callable[[str], bool], compact: bool = True) -> str:
    """The groups the predicate keeps, as Hydra's help writes them: ``group: opt1, opt2`` a line (compact) or
    the group then its options indented a line each."""
    lines = []
    for group in sorted(g for g in groups if predicate(g)):
        if compact:
            lines.append(f"{group}: {', '.join(groups[group])}\n")
        else:
            lines.append(f"{group}:\n" + "\n".join(f"  {o}" for o in groups[group]) + "\n")
    return "".join(lines)


def _help_sources(config_loader: object) -> list[ConfigSource]:
    """The config sources ``--help`` lists: the loader's (the package, ``--config-dir``/``--config-path``, the
    schema store) and, where the composed config names a ``hydra.searchpath``, those folders, ahead of the
    schema as Hydra orders them (Hydra's own help leaves them out). Uses Hydra private names
    (``ConfigRepository``, the loader's ``config_search_path``): :func:`fast_group_listing` falls back to
    Hydra's listing where they fail."""
    from hydra._internal.config_repository import ConfigRepository

    searchpath = list(HydraConfig.get().searchpath or [])
    if not searchpath:
        return list(config_loader.get_sources())
    search_path = copy.deepcopy(config_loader.config_search_path)
    schema = search_path.get_path().pop(-1)
    if schema.provider != "schema":
        raise ValueError(f"the last config source is {schema.provider}, not the schema store")
    for path in searchpath:
        search_path.append(provider="hydra.searchpath", path=path)
    search_path.append("schema", "structured://")
    return list(ConfigRepository(config_search_path=search_path).get_sources())


@contextlib.contextmanager
def fast_group_listing() -> Iterator[None]:
    """While inside, Hydra's app help lists the config groups once through the loader's sources.

    Hydra's own ``format_config_groups`` asks its loader for each group's options, and every ask deep-copies
    the whole config repository (with the ConfigStore): ~160 copies, seconds, for this package's groups. The rest of
    the help (template, composition with the overrides, their errors, the printed config) stays Hydra's.
    This patches a private Hydra method (``hydra._internal.hydra.Hydra.format_config_groups``); where that is
    gone or the fast listing raises, Hydra's own listing answers.
    """
    try:
        from hydra._internal.hydra import Hydra

        hydras_listing = Hydra.format_config_groups
    except (ImportError, AttributeError):
        yield
        return
    listed: dict[int, dict[str, list[str]]] = {}  # one listing a Hydra (app groups, then hydra/ groups)

    def format_config_groups(self: Hydra, predicate: Callable[[str], bool], compact: bool = True) -> str:
        try:
            if id(self) not in listed:
                listed[id(self)] = list_group_options(_help_sources(self.config_loader))
            return format_group_options(listed[id(self)], predicate, compact)
        except Exception:
            return hydras_listing(self, predicate, compact)

    Hydra.format_config_groups = format_config_groups
    try:
        yield
    finally:
        Hydra.format_config_groups = hydras_listing
