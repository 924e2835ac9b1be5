"""The error every reader raises for a bad file: it names the file, the line and what was expected."""

from __future__ import annotations

from pathlib import Path


class MVSFormatError(ValueError):
    """A file on disk does not match its format (or the dataset it belongs to)."""

    def __init__(self, path: str | Path, message: str, line: int | None = None) -> None:
        self.path = Path(path)
        self.line = line
        where = f"{self.path}" if line is None else f"{self.path}, line {line}"
        super().__init__(f"{where}: {message}")
