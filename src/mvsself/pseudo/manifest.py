"""Stage folders with manifests: what a stage was run on and with, and whether it finished.

Each stage of a round writes into its own folder; ``manifest.json`` records its parameters,
the fingerprints of its inputs (the upstream stages' manifests, the network weights), the
package versions and, once every item is written, ``complete: true`` with a summary. A rerun
with the same fingerprint skips a complete stage and, inside an incomplete one, every item
whose output exists (outputs are written atomically, so an existing file is a finished one).
A different fingerprint means the outputs are stale: they are removed and the stage reruns.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from pathlib import Path
from typing import Any

from mvsself.io import atomic_write

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for package, distributions in (
        ("mvsself", ["mvsself"]),
        ("torch", ["torch"]),
        ("numpy", ["numpy"]),
        ("open3d", ["open3d", "open3d-cpu"]),
    ):
        out[package] = "unknown"
        for distribution in distributions:
            try:
                out[package] = version(distribution)
                break
            except PackageNotFoundError:
                continue
    return out


def fingerprint(value: Any) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()[:16]


class StageDir:
    """The folder ``root/name`` of one stage; open it with :meth:`begin`."""

    def __init__(self, root: Path, name: str, params: dict, inputs: dict[str, str]) -> None:
        self.name, self.path = name, Path(root) / name
        self.params, self.inputs = params, inputs
        self.fingerprint = fingerprint({"stage": name, "params": params, "inputs": inputs})

    @property
    def manifest_path(self) -> Path:
        return self.path / MANIFEST

    def read(self) -> dict | None:
        if not self.manifest_path.is_file():
            return None
        try:
            return json.loads(self.manifest_path.read_text())
        except json.JSONDecodeError:
            return None  # only a foreign file can be torn: ours are written atomically

    @property
    def complete(self) -> bool:
        manifest = self.read()
        return bool(manifest and manifest.get("fingerprint") == self.fingerprint and manifest.get("complete"))

    @property
    def summary(self) -> dict:
        return (self.read() or {}).get("summary", {})

    def begin(self) -> bool:
        """Prepare the folder; ``True`` when the stage is already complete (nothing to do)."""
        manifest = self.read()
        if manifest is not None and manifest.get("fingerprint") == self.fingerprint:
            return bool(manifest.get("complete"))
        if self.path.exists() and any(self.path.iterdir()):
            reason = "no manifest" if manifest is None else "different parameters or inputs"
            log.warning("%s: outputs in %s are stale (%s); recomputing", self.name, self.path, reason)
            shutil.rmtree(self.path)
        self._write(complete=False, summary={})
        return False

    def finish(self, summary: dict) -> None:
        self._write(complete=True, summary=summary)

    def _write(self, complete: bool, summary: dict) -> None:
        manifest = {
            "stage": self.name,
            "fingerprint": self.fingerprint,
            "params": self.params,
            "inputs": self.inputs,
            "versions": _versions(),
            "complete": complete,
            "summary": summary,
            "written": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        with atomic_write(self.manifest_path, "w") as f:
            json.dump(manifest, f, indent=2, default=str)
