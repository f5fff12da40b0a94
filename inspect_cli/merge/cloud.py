"""The merged cloud: every station's cloud.las corrected and concatenated into one LAS 1.4 file.

Point format 6, scale 0.001 (site units), offsets at the whole units below the smallest corrected
coordinate, the CRS as a WKT VLR (laspy), each point's station number in ``point_source_id``. Read,
corrected and written ``chunk_points`` at a time, so memory does not grow with the clouds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..georef import SiteCRS
from .correction import apply
from .inputs import Station

SCALE = 0.001
"""LAS coordinate step, site units."""

COPIED = ("intensity", "classification", "gps_time")
"""Dimensions carried over from a station's cloud when it has them."""


def _corrected_bounds(station: Station, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    import laspy

    with laspy.open(str(station.cloud_las)) as f:
        lo, hi, n = np.asarray(f.header.mins), np.asarray(f.header.maxs), int(f.header.point_count)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    p = apply(theta, station.centre_xy, corners)
    return p.min(axis=0), p.max(axis=0), n


def write_merged_cloud(
    path: Path, stations: list[Station], theta: np.ndarray, crs: SiteCRS, chunk_points: int
) -> tuple[int, ...]:
    """Write the corrected clouds of ``stations`` (corrections ``theta`` ``(S, 4)``) to ``path``; points per station."""
    import laspy

    bounds = [_corrected_bounds(s, t) for s, t in zip(stations, theta, strict=True)]
    filled = [b for b in bounds if b[2] > 0]
    lo = np.min([b[0] for b in filled], axis=0) if filled else np.zeros(3)
    hdr = laspy.LasHeader(point_format=6, version="1.4")
    hdr.scales = np.full(3, SCALE)
    hdr.offsets = np.floor(lo)
    hdr.add_crs(crs.pyproj())
    written = []
    with laspy.open(str(path), mode="w", header=hdr) as out:
        for s, t in zip(stations, theta, strict=True):
            n = 0
            with laspy.open(str(s.cloud_las)) as f:
                have = set(f.header.point_format.dimension_names)
                for chunk in f.chunk_iterator(chunk_points):
                    p = apply(t, s.centre_xy, np.stack([chunk.x, chunk.y, chunk.z], axis=1))
                    rec = laspy.ScaleAwarePointRecord.zeros(len(p), header=hdr)
                    rec.x, rec.y, rec.z = p[:, 0], p[:, 1], p[:, 2]
                    rec.point_source_id = np.full(len(p), s.id, np.uint16)
                    # Format 6 numbers returns from 1; clouds of reconstructed points have one return each.
                    rec.return_number = np.ones(len(p), np.uint8)
                    rec.number_of_returns = np.ones(len(p), np.uint8)
                    for name in COPIED:
                        if name in have:
                            rec[name] = chunk[name]
                    out.write_points(rec)
                    n += len(p)
            written.append(n)
    return tuple(written)
