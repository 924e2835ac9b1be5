"""A folder of photographs, checked before structure from motion starts: cheap, and with no heavy import.

:func:`scan_photo_folder` lists the photographs (by suffix, :data:`IMAGE_SUFFIXES`, any case) at the top of
the folder, skips every other entry (listed in the log) and reads each photograph through (PIL,
:func:`decoded_size`): at least three, every one decodable, or an error naming them. Photographs of several
sizes are allowed (structure from motion gives each size its own camera) and reported. A folder whose entries
have not changed (names, sizes, modification times) since its last scan in this process is not read again: the
preflight's scan serves the task.
:func:`check_sfm_output` refuses an output scene folder that holds another dataset or import.

This module's own code imports the standard library and, inside the functions, PIL: no torch, no pycolmap, no
Lightning (its checks of DTU's 49 photographs take 0.2 s). Its errors are the ones the command line reports without
a traceback, neither of which needs torch: ``FileNotFoundError`` (a missing folder) and
:class:`~mvsself.tasks.preflight.InputError` (a folder or file that is not what it should be, or a value that
cannot work), imported only to be raised; ``FileExistsError`` for an output folder in use.
"""

from __future__ import annotations

import importlib.util
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)

# the suffixes (compared in lower case) taken for photographs; COLMAP reads all of them
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")
MIN_IMAGES = 3
WORK_DIR = "sfm"  # the structure-from-motion folder inside the layout's scene folder (the default)
_IMPORT_MANIFEST = "import.json"  # mvsself.photos.importer's (read here without importing it)
_MAX_LISTED = 10  # names an error or a log line lists
PHOTOS_EXTRA = "pip install 'mvsself[photos]'"


@dataclass(frozen=True)
class PhotoFolder:
    """The photographs of one folder, in name order; sizes are (width, height) as stored (EXIF orientation
    not applied, as COLMAP reads them)."""

    root: Path
    names: tuple[str, ...]
    sizes: dict[str, tuple[int, int]] = field(repr=False)
    skipped: tuple[str, ...] = ()  # entries that are not photographs (other suffixes, folders)

    def by_size(self) -> dict[tuple[int, int], list[str]]:
        """The photographs' names by (width, height), the sizes in order of their first photograph."""
        groups: dict[tuple[int, int], list[str]] = {}
        for name in self.names:
            groups.setdefault(self.sizes[name], []).append(name)
        return groups


_last_scan: dict[tuple, PhotoFolder] = {}  # the folder's state -> its photographs (the last folder scanned)


def scan_photo_folder(folder: str | Path, min_images: int = MIN_IMAGES) -> PhotoFolder:
    """The photographs in ``folder`` (see the module docstring); an error naming the folder, or every
    photograph that does not decode, before any work."""
    root = Path(folder)
    if not root.exists():
        raise FileNotFoundError(f"{root}: the folder of photographs does not exist (photos.images)")
    if not root.is_dir():
        raise input_error(root, "is not a folder of photographs (photos.images)")
    entries = sorted(root.iterdir(), key=lambda p: p.name)
    stats = [(p.name, p.stat()) for p in entries]
    state = (str(root), min_images, tuple((name, st.st_size, st.st_mtime_ns) for name, st in stats))
    if state in _last_scan:
        return _last_scan[state]
    photos = _scan(root, entries, min_images)
    _last_scan.clear()
    _last_scan[state] = photos
    return photos


def _scan(root: Path, entries: list[Path], min_images: int) -> PhotoFolder:
    names, skipped = [], []
    for path in entries:
        if path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES:
            names.append(path.name)
        else:
            skipped.append(path.name + ("/" if path.is_dir() else ""))
    if skipped:
        log.info("%s: skipped %d entries that are not photographs: %s", root, len(skipped), _listed(skipped))
    if len(names) < min_images:
        found = f": {', '.join(names)}" if names else ""
        raise input_error(
            root,
            f"holds {len(names)} photographs{found} (suffixes {', '.join(IMAGE_SUFFIXES)}); structure from "
            f"motion needs at least {min_images}",
        )
    sizes, bad = {}, []
    for name in names:
        try:
            sizes[name] = decoded_size(root / name)
        except OSError as error:  # PIL's UnidentifiedImageError and truncated files are OSErrors
            bad.append(f"{name} ({error})")
    if bad:
        raise input_error(root, f"{len(bad)} photographs do not decode: {'; '.join(bad)}")
    photos = PhotoFolder(root, tuple(names), sizes, tuple(skipped))
    groups = photos.by_size()
    if len(groups) > 1:
        log.info(
            "%s: photographs of %d sizes, one camera each: %s",
            root,
            len(groups),
            ", ".join(f"{w}x{h} ({len(n)})" for (w, h), n in groups.items()),
        )
    return photos


def decoded_size(path: Path) -> tuple[int, int]:
    """(width, height) of the image file ``path``, read through all of its data: a PNG's chunks and their
    checksums (PIL's ``verify``, 7 times faster than decoding: 0.2 s for DTU's 49 photographs), a JPEG decoded
    at an eighth of its size, any other decoded whole; ``OSError`` if it does not decode."""
    from PIL import Image

    with Image.open(path) as image:
        size = image.size
        if image.format == "PNG":
            image.verify()
        else:
            if image.format == "JPEG":
                image.draft("RGB", (max(1, size[0] // 8), max(1, size[1] // 8)))
            image.load()
    return size


def layout_size(sizes: Sequence[tuple[int, int]], image_size: Sequence[int] | None, max_side: int | None) -> None:
    """The photographs of ``sizes`` give the layout's views one size (the importer's rule: ``image_size``, else
    the longer side at most ``max_side``, aspect kept, else as they are); else an error naming them,
    before structure from motion runs for minutes."""
    if image_size is not None:
        return
    out = set()
    for width, height in sizes:
        if max_side is None or max(width, height) <= max_side:
            out.add((width, height))
        else:
            scale = max_side / max(width, height)
            out.add((max(1, round(width * scale)), max(1, round(height * scale))))
    if len(out) > 1:
        raise input_error(
            "photos.image_size",
            f"the photographs have sizes {sorted(set(sizes))}, which give views of sizes {sorted(out)}; the layout "
            "has one size: set photos.image_size=[width,height]",
        )


def check_sfm_output(scene_dir: Path, images: Path, overwrite: bool, work_dir: Path | None = None) -> None:
    """``scene_dir`` (the layout's scene folder) is new, holds only this folder's structure from motion
    (``work_dir``, default ``scene_dir/sfm``) and its import, or ``overwrite`` is set; else ``FileExistsError``."""
    work_dir = work_dir or scene_dir / WORK_DIR
    if not overwrite:
        source = sfm_source(work_dir)
        if source is not None and source != str(images.resolve()):
            raise FileExistsError(
                f"{work_dir} holds the structure from motion of another folder ({source}); choose another "
                "photos.scene or photos.out, or set photos.overwrite=true"
            )
    if overwrite or not scene_dir.exists():
        return
    if not scene_dir.is_dir():
        raise FileExistsError(f"{scene_dir} exists and is not a folder; choose another photos.scene or photos.out")
    manifest = scene_dir / _IMPORT_MANIFEST
    if manifest.is_file():
        if imported_from(manifest) == str((work_dir / "sparse" / "0").resolve()):
            return  # this folder's own import: redone or resumed
        raise FileExistsError(
            f"{scene_dir} holds another import (of {imported_from(manifest)}); choose another photos.scene or "
            "photos.out, or set photos.overwrite=true"
        )
    others = [p.name for p in scene_dir.iterdir() if p != work_dir and not p.name.startswith(".")]
    if others:
        raise FileExistsError(
            f"{scene_dir} exists and holds other files ({_listed(others)}); choose another photos.scene or "
            "photos.out, or set photos.overwrite=true"
        )


def sfm_source(work_dir: Path) -> str | None:
    """The photo folder whose structure from motion ``work_dir`` holds (its first stage's marker), if any."""
    marker = work_dir / "features" / "done.json"
    try:
        return json.loads(marker.read_text())["params"]["folder"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def imported_from(manifest: Path) -> str | None:
    """The model an import's manifest names as its source (None: unreadable)."""
    try:
        return json.loads(manifest.read_text())["source"]["model"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def check_pycolmap() -> None:
    """pycolmap is installed (found, not imported); else an ``ImportError`` naming the extra."""
    if importlib.util.find_spec("pycolmap") is None:
        raise ImportError(f"structure from motion needs pycolmap: {PHOTOS_EXTRA}")


def input_error(where: str | Path, message: str) -> Exception:
    """An :class:`~mvsself.tasks.preflight.InputError` ``"{where}: {message}"``, which the command line reports
    without a traceback (imported now: :class:`~mvsself.io.MVSFormatError` would bring torch)."""
    from mvsself.tasks.preflight import InputError

    return InputError(f"{where}: {message}")


def _listed(names: Sequence[str]) -> str:
    return ", ".join(names[:_MAX_LISTED]) + (f", ... ({len(names)} in all)" if len(names) > _MAX_LISTED else "")
