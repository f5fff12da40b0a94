"""PCD point clouds (the PCL format LiDAR drivers write), binary or ASCII, float32 fields.

Read and written with numpy rather than open3d: it is a 10-line header plus one array, it keeps
extra fields (intensity, ring, time) that open3d's legacy reader drops, and it keeps open3d's
import cost out of the prior stage.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputDataError
from .atomic import atomic_path


def write_pcd(path: str | os.PathLike, fields: dict[str, np.ndarray]) -> Path:
    """Write columns of equal length (``x``, ``y``, ``z`` first) as a binary PCD v0.7 file."""
    path = Path(path)
    names = list(fields)
    n = len(next(iter(fields.values())))
    rec = np.empty(n, dtype=[(k, "<f4") for k in names])
    for k in names:
        rec[k] = fields[k]
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(names)}\nSIZE {' '.join('4' for _ in names)}\nTYPE {' '.join('F' for _ in names)}\n"
        f"COUNT {' '.join('1' for _ in names)}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header.encode("ascii"))
            f.write(rec.tobytes())
    return path


_TYPES = {
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("U", 1): "u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("I", 1): "i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
}


def read_pcd(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a PCD file (binary or ascii) into float64 columns; raises InputDataError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise InputDataError(f"point cloud not found: {path}")
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise InputDataError(f"{path}: truncated PCD header")
        line = raw[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        names = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(names))]
        n = int(header["POINTS"][0])
        mode = header["DATA"][0]
    except (KeyError, ValueError, IndexError) as err:
        raise InputDataError(f"{path}: not a PCD file (bad header: {err})") from err
    if any(c != 1 for c in counts):
        raise InputDataError(f"{path}: PCD fields with COUNT > 1 are not supported")
    try:
        dtype = np.dtype([(nm, _TYPES[(t, s)]) for nm, t, s in zip(names, types, sizes, strict=True)])
    except KeyError as err:
        raise InputDataError(f"{path}: unsupported PCD field type {err}") from err
    if mode == "binary":
        if len(raw) - pos < n * dtype.itemsize:
            raise InputDataError(f"{path}: truncated PCD data ({n} points announced)")
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
        out = {nm: rec[nm].astype(np.float64) for nm in names}
    elif mode == "ascii":
        try:
            arr = (
                np.loadtxt(raw[pos:].decode("ascii").splitlines(), ndmin=2)
                if n
                else np.zeros((0, len(names)))
            )
        except ValueError as err:
            raise InputDataError(f"{path}: bad ASCII PCD data ({err})") from err
        out = {nm: arr[:, i].astype(np.float64) for i, nm in enumerate(names)}
    else:
        raise InputDataError(f"{path}: PCD DATA mode '{mode}' is not supported (use binary or ascii)")
    for k in ("x", "y", "z"):
        if k not in out:
            raise InputDataError(f"{path}: PCD has no '{k}' field")
    return out
