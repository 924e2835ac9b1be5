"""MVSNet ``pair.txt``: the ranked source views of every reference view.

::

    49                      <- number of reference views
    0                       <- reference id
    10 10 2346.4 1 2036.5 ...   <- count, then (source id, score) pairs, best first
"""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path

from mvsself.io.atomic import atomic_write
from mvsself.io.errors import MVSFormatError

Pairs = dict[int, list[tuple[int, float]]]


def read_pair_file(path: str | Path, known_views: Collection[int] | None = None) -> Pairs:
    """Parse ``pair.txt``; with ``known_views``, every id it names must be one of them."""
    path = Path(path)
    try:
        lines = [(i + 1, line.split()) for i, line in enumerate(path.read_text().splitlines()) if line.strip()]
    except FileNotFoundError:
        raise MVSFormatError(path, "pair file does not exist") from None
    if not lines:
        raise MVSFormatError(path, "pair file is empty")

    def integer(lineno: int, token: str, what: str) -> int:
        try:
            return int(token)
        except ValueError:
            raise MVSFormatError(path, f"expected an integer {what}, got {token!r}", lineno) from None

    n_views = integer(lines[0][0], lines[0][1][0], "view count")
    if len(lines[0][1]) != 1 or n_views < 1:
        raise MVSFormatError(path, f"first line must be the positive view count, got {' '.join(lines[0][1])!r}", 1)
    if len(lines) < 1 + 2 * n_views:
        raise MVSFormatError(
            path, f"declares {n_views} views but has entries for only {(len(lines) - 1) // 2} (truncated?)"
        )
    pairs: Pairs = {}
    for k in range(n_views):
        (ref_line, ref_tokens), (src_line, src_tokens) = lines[1 + 2 * k], lines[2 + 2 * k]
        if len(ref_tokens) != 1:
            raise MVSFormatError(path, f"expected a single reference id, got {' '.join(ref_tokens)!r}", ref_line)
        ref = integer(ref_line, ref_tokens[0], "reference id")
        if ref in pairs:
            raise MVSFormatError(path, f"reference view {ref} is listed twice", ref_line)
        count = integer(src_line, src_tokens[0], "source count")
        if len(src_tokens) != 1 + 2 * count:
            raise MVSFormatError(
                path,
                f"view {ref}: declares {count} sources, so expected {1 + 2 * count} numbers, got {len(src_tokens)}",
                src_line,
            )
        sources = []
        for j in range(count):
            src = integer(src_line, src_tokens[1 + 2 * j], "source id")
            try:
                score = float(src_tokens[2 + 2 * j])
            except ValueError:
                raise MVSFormatError(path, f"view {ref}: bad score {src_tokens[2 + 2 * j]!r}", src_line) from None
            if src == ref:
                raise MVSFormatError(path, f"view {ref} lists itself as a source", src_line)
            sources.append((src, score))
        pairs[ref] = sources
    if len(lines) > 1 + 2 * n_views:
        raise MVSFormatError(path, f"declares {n_views} views but has more lines", lines[1 + 2 * n_views][0])
    if known_views is not None:
        check_pair_views(path, pairs, known_views)
    return pairs


def check_pair_views(path: str | Path, pairs: Pairs, known_views: Collection[int]) -> None:
    """Every view the pairs name (read from ``path``) must be one of ``known_views``."""
    known = set(known_views)
    for ref, sources in pairs.items():
        missing = [v for v in [ref, *(s for s, _ in sources)] if v not in known]
        if missing:
            raise MVSFormatError(path, f"view {ref}'s entry names views without camera or image: {missing}")


def write_pair_file(path: str | Path, pairs: Pairs) -> None:
    lines = [str(len(pairs))]
    for ref in sorted(pairs):
        lines.append(str(ref))
        lines.append(" ".join([str(len(pairs[ref]))] + [f"{s} {score:.4f}" for s, score in pairs[ref]]))
    with atomic_write(path, "w") as f:
        f.write("\n".join(lines) + "\n")
