"""One runner for every stage of a round: the stage's folder and manifest, the per-item resume, the ranks'
shares and the progress bar, by the same code whichever stage it runs.

A stage (:class:`Stage`) says what it is -- its folder, parameters and the fingerprints of what it reads --,
what its items are, which files one item leaves, how to make items and how to summarise them;
:func:`run_stage` does the rest. Rank 0 alone opens the stage (removing stale outputs) while the others
wait; every rank then takes its contiguous share of the items (:func:`mvsself.dist.shard`), skips those
whose files all exist (written atomically, so an existing file is a finished one) and makes the rest;
rank 0 finishes the stage with the summary of every rank's results once all have written theirs.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from functools import cached_property
from pathlib import Path
from typing import ClassVar, Generic, TypeVar

from tqdm import tqdm

from mvsself import dist
from mvsself.pseudo.layout import RoundLayout
from mvsself.pseudo.manifest import StageDir

Item = TypeVar("Item")
Result = TypeVar("Result")


class Stage(ABC, Generic[Item, Result]):
    """One stage of a round over the files of ``layout``."""

    name: ClassVar[str]  # the key of its time in the round's metrics
    folder: ClassVar[str]  # its folder in the round (a :class:`RoundLayout` stage name)
    unit: ClassVar[str]  # what an item is, for the progress bar

    layout: RoundLayout

    @abstractmethod
    def params(self) -> dict:
        """What the stage is run with (recorded in the manifest, part of the fingerprint)."""

    @abstractmethod
    def inputs(self) -> dict:
        """The fingerprints of what the stage reads (upstream stages, weights)."""

    @abstractmethod
    def items(self) -> list[Item]:
        """Every item of the stage, in the order the ranks share them."""

    @abstractmethod
    def outputs(self, item: Item) -> list[Path]:
        """The files ``item`` leaves: when all exist, the item is done."""

    def run(self, items: Sequence[Item]) -> Iterator[Result]:
        """Make ``items`` (none of them done), one result each, in order. A stage that makes several
        items better together (one data loader, one scene's maps read once) overrides this."""
        for item in items:
            yield self.run_item(item)

    def run_item(self, item: Item) -> Result:
        raise NotImplementedError(f"{type(self).__name__} makes its items together (run)")

    def summarise(self, results: list[Result]) -> dict:
        """The stage's summary from the results of the items made in this run (every rank's, in item
        order; done items have none: what the summary needs of them is read from their files)."""
        return {}

    @cached_property
    def stage_dir(self) -> StageDir:
        return StageDir(self.layout.root, self.folder, self.params(), self.inputs())

    @property
    def fingerprint(self) -> str:
        return self.stage_dir.fingerprint


def unwritten(paths: Sequence[Path]) -> list[Path]:
    """Those of an item's ``paths`` still to write. An item is done when none is left; a stage whose item is
    several files writes only these, so an item stopped part way keeps the files it finished."""
    return [p for p in paths if not p.is_file()]


def run_stage(stage: Stage, progress: bool = True) -> dict:
    """Unless ``stage`` is complete, this rank's share of its items that are not done, then (rank 0)
    the manifest with the summary of every rank's results; the stage's summary (with ``seconds``)
    either way, the same on every rank."""
    folder = stage.stage_dir
    if not dist.on_rank_zero(folder.begin):
        start = time.perf_counter()
        parts = dist.gather(lambda: _run_share(stage, progress and dist.rank() == 0))
        results = [result for part in parts for result in part]
        dist.on_rank_zero(lambda: folder.finish({**stage.summarise(results), "seconds": time.perf_counter() - start}))
    return dist.on_rank_zero(lambda: folder.summary)


def _run_share(stage: Stage, progress: bool) -> list:
    todo = [item for item in dist.shard(stage.items()) if unwritten(stage.outputs(item))]
    results = []
    with tqdm(total=len(todo), desc=f"{stage.name} {len(todo)} {stage.unit}", disable=not progress, leave=False) as bar:
        for result in stage.run(todo):
            results.append(result)
            bar.update()
    return results
