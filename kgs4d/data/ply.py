"""Reading point clouds from PLY files (ascii and binary little-endian), as shipped by 4D-GS / 3D-GS datasets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from kgs4d.data.frame import PointCloud
from kgs4d.data.validate import DatasetError, MissingFileError

__all__ = ["read_ply"]

_TYPES = {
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


def _parse_header(path: Path, data: bytes) -> tuple[str, list[tuple[str, int, list[tuple[str, str]]]], int]:
    """Return the format, the elements ``(name, count, [(property, numpy type)])`` and the offset of the body."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise DatasetError(f"{path}: not a PLY file (no 'ply' magic or no 'end_header')")
    body = data.index(b"\n", end) + 1 if b"\n" in data[end:] else len(data)
    fmt = ""
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for line in data[:end].decode("ascii", errors="replace").splitlines()[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements and len(words) >= 3:
            if words[1] == "list":
                elements[-1][2].append((words[-1], "list"))
            elif words[1] in _TYPES:
                elements[-1][2].append((words[2], _TYPES[words[1]]))
            else:
                raise DatasetError(f"{path}: unknown PLY property type {words[1]!r}")
        else:
            raise DatasetError(f"{path}: malformed PLY header line {line!r}")
    if fmt not in ("ascii", "binary_little_endian"):
        raise DatasetError(f"{path}: PLY format {fmt or '(none)'!r} not supported (ascii, binary_little_endian)")
    return fmt, elements, body


def _vertex_table(path: Path, data: bytes) -> np.ndarray:
    """The vertex element as a structured array."""
    fmt, elements, body = _parse_header(path, data)
    names = [name for name, _, _ in elements]
    if "vertex" not in names:
        raise DatasetError(f"{path}: PLY file has no 'vertex' element")
    before = elements[: names.index("vertex")]
    _, count, props = elements[names.index("vertex")]
    if any(kind == "list" for _, kind in props) or any(kind == "list" for e in before for _, kind in e[2]):
        raise DatasetError(f"{path}: PLY list properties before or in the vertex element are not supported")
    dtype = np.dtype([(name, "<" + kind) for name, kind in props])
    try:
        if fmt == "ascii":
            lines = data[body:].decode("ascii").split("\n")
            skip = sum(e[1] for e in before)
            rows = [line.split() for line in lines[skip : skip + count]]
            table = np.array([tuple(row) for row in rows], dtype=dtype) if count else np.zeros(0, dtype)
        else:
            skip = sum(e[1] * np.dtype([(n, "<" + k) for n, k in e[2]]).itemsize for e in before)
            table = np.frombuffer(data, dtype=dtype, count=count, offset=body + skip)
    except (ValueError, TypeError, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: truncated or malformed PLY vertex data ({err})") from None
    if len(table) != count:
        raise DatasetError(f"{path}: PLY header announces {count} vertices, the file holds {len(table)}")
    return table


def _color(path: Path, name: str, values: np.ndarray) -> np.ndarray:
    """One colour channel as floats: integers scaled by their bit depth (wider than 16 bits: 0..255), floats as-is."""
    if values.dtype.kind not in "ui":
        return values.astype(np.float64)
    if values.dtype.itemsize <= 2:
        return values / (255.0 if values.dtype.itemsize == 1 else 65535.0)
    if len(values) and (values.min() < 0 or values.max() > 255):
        raise DatasetError(
            f"{path}: PLY colour property {name!r} of type {values.dtype.name} holds values outside 0..255 "
            f"(range {values.min()}..{values.max()})"
        )
    return values / 255.0


def read_ply(path: Path | str) -> PointCloud:
    """Read the points and colours of a PLY point cloud.

    Properties ``x y z`` are required; ``red green blue`` are read as integers (8-bit types divided by 255,
    16-bit ones by 65535, wider ones by 255 and they must lie in 0..255) or as floats in [0, 1]; without colours
    every point is grey (0.5).

    Args:
        path: the PLY file.

    Returns:
        The point cloud, non-empty, finite.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"{path}: point cloud file is missing")
    table = _vertex_table(path, path.read_bytes())
    fields = table.dtype.names or ()
    missing = [name for name in ("x", "y", "z") if name not in fields]
    if missing:
        raise DatasetError(f"{path}: PLY vertex element lacks properties {missing}")
    points = np.stack([table[name].astype(np.float64) for name in ("x", "y", "z")], axis=-1)
    if all(name in fields for name in ("red", "green", "blue")):
        colors = np.stack([_color(path, name, table[name]) for name in ("red", "green", "blue")], axis=-1)
    else:
        colors = np.full_like(points, 0.5)
    if len(points) == 0:
        raise DatasetError(f"{path}: point cloud is empty")
    if not (np.isfinite(points).all() and np.isfinite(colors).all()):
        raise DatasetError(f"{path}: point cloud holds non-finite values")
    if colors.min() < 0.0 or colors.max() > 1.0:
        raise DatasetError(f"{path}: point colours lie outside [0, 1] (range {colors.min()}..{colors.max()})")
    return PointCloud(points=torch.from_numpy(points).float(), colors=torch.from_numpy(colors).float())
