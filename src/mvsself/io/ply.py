"""Point-cloud PLY files (ascii or binary), read and written without Open3D.

Reads the ``vertex`` element: positions ``x y z`` and, when present, normals
``nx ny nz`` and colours ``red green blue``. Writes binary little-endian.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mvsself.io.atomic import atomic_write
from mvsself.io.errors import MVSFormatError

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


@dataclass
class PointCloud:
    points: np.ndarray  # (N, 3) float
    colors: np.ndarray | None = None  # (N, 3) uint8
    normals: np.ndarray | None = None  # (N, 3) float


def read_ply(path: str | Path) -> PointCloud:
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MVSFormatError(path, "PLY file does not exist") from None
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MVSFormatError(path, "not a PLY file (missing 'ply' magic or 'end_header')")
    body_start = data.index(b"\n", end) + 1
    header = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for lineno, line in enumerate(header, start=1):
        tokens = line.split()
        if not tokens or tokens[0] in ("ply", "comment", "obj_info"):
            continue
        if tokens[0] == "format":
            fmt = tokens[1]
        elif tokens[0] == "element":
            if len(tokens) != 3 or not tokens[2].isdigit():
                raise MVSFormatError(path, f"expected 'element <name> <count>', got {line.strip()!r}", lineno)
            elements.append((tokens[1], int(tokens[2]), []))
        elif tokens[0] == "property":
            if not elements:
                raise MVSFormatError(path, "property before any element", lineno)
            if len(tokens) < 3:
                raise MVSFormatError(path, f"expected 'property <type> <name>', got {line.strip()!r}", lineno)
            if tokens[1] == "list":
                elements[-1][2].append((tokens[-1], "list"))
            elif tokens[1] in _PLY_TYPES:
                elements[-1][2].append((tokens[2], _PLY_TYPES[tokens[1]]))
            else:
                raise MVSFormatError(path, f"unknown property type {tokens[1]!r}", lineno)
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise MVSFormatError(path, f"unsupported PLY format {fmt!r}")
    if not elements or elements[0][0] != "vertex":
        raise MVSFormatError(path, "the first element must be 'vertex'")
    _, count, props = elements[0]
    if any(kind == "list" for _, kind in props):
        raise MVSFormatError(path, "list properties on vertices are not supported")
    names = [name for name, _ in props]
    if not {"x", "y", "z"} <= set(names):
        raise MVSFormatError(path, f"vertices need x, y, z properties, found {names}")
    if fmt == "ascii":
        rows = data[body_start:].decode("ascii", errors="replace").splitlines()[:count]
        if len(rows) < count:
            raise MVSFormatError(path, f"truncated: header declares {count} vertices, found {len(rows)}")
        try:
            table = np.array([[float(v) for v in row.split()[: len(names)]] for row in rows], dtype=np.float64)
        except ValueError as error:
            raise MVSFormatError(path, f"bad vertex value: {error}") from None
        if table.shape != (count, len(names)):
            raise MVSFormatError(path, f"vertex rows must have {len(names)} values")
        column = {name: table[:, i] for i, name in enumerate(names)}
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(name, order + kind) for name, kind in props])
        if len(data) - body_start < dtype.itemsize * count:
            raise MVSFormatError(path, f"truncated: {count} vertices need {dtype.itemsize * count} bytes")
        table = np.frombuffer(data, dtype=dtype, count=count, offset=body_start)
        column = {name: table[name] for name in names}
    points = np.stack([column["x"], column["y"], column["z"]], axis=1).astype(np.float64)
    if not np.isfinite(points).all():
        raise MVSFormatError(path, f"{int((~np.isfinite(points)).any(axis=1).sum())} vertices have NaN/inf coordinates")
    colors = normals = None
    if {"red", "green", "blue"} <= set(names):
        colors = np.stack([column["red"], column["green"], column["blue"]], axis=1).astype(np.uint8)
    if {"nx", "ny", "nz"} <= set(names):
        normals = np.stack([column["nx"], column["ny"], column["nz"]], axis=1).astype(np.float32)
    return PointCloud(points, colors, normals)


def ply_vertex_count(path: str | Path) -> int:
    """The vertex count a PLY file's header declares (0 without a vertex element), its data unread."""
    with open(path, "rb") as f:
        for line in f:
            if line.startswith(b"element vertex"):
                return int(line.split()[2])
            if line.startswith(b"end_header"):
                break
    return 0


def write_ply(path: str | Path, cloud: PointCloud) -> None:
    n = len(cloud.points)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if cloud.normals is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if cloud.colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    table = np.empty(n, dtype=np.dtype(fields))
    table["x"], table["y"], table["z"] = np.asarray(cloud.points, dtype=np.float64).T
    if cloud.normals is not None:
        table["nx"], table["ny"], table["nz"] = np.asarray(cloud.normals).T
    if cloud.colors is not None:
        table["red"], table["green"], table["blue"] = np.asarray(cloud.colors, dtype=np.uint8).T
    type_name = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property {type_name[kind]} {name}" for name, kind in fields]
    header.append("end_header")
    with atomic_write(path) as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(table.tobytes())
