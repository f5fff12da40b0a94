"""The stations of a merged survey in a report: what merge.json says of them and where each one surveyed.

A DEM written by ``inspect merge`` (or ``inspect survey JOB``) has merge.json beside it. The report
states the CRS, each station's correction with its sigma and its overlap residuals before and after the
co-registration, and draws each station's footprint on the maps: the cells its own survey covered
(its dem.tif, holes filled, on a coarse raster so the outline stays a line), moved by its correction. A
station whose survey folder is no longer where merge.json says is outlined by the merged DEM's
``station`` band instead (the cells it weighs most in), and the report says which source was used.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.dem import Dem, Grid, read_dem
from ..merge.correction import rotate_xy

log = logging.getLogger(__name__)

MERGE_JSON = "merge.json"
OUTLINE_CELL_M = 0.25
"""Edge of the raster a footprint is outlined on: coarse enough that a survey's ragged edge is one line."""


@dataclass(frozen=True)
class StationOutline:
    """One station's footprint as drawn on the maps."""

    id: int
    """merge.json's 1-based station number (the merged DEM's ``station`` band)."""
    label: str
    """What the map writes beside it: the survey folder's name."""
    segments: np.ndarray
    """(K, 2, 2) x y of the ends of every boundary edge, absolute site coordinates."""
    centre_xy: tuple[float, float]
    """Where the label goes: the footprint's centroid."""
    source: str
    """``station dem.tif`` (its own survey) or ``merged station band`` (where it weighs most)."""


def read_merge(dem_path: Path) -> dict | None:
    """merge.json beside ``dem_path`` (a merged survey's DEM), or None for a survey of one station.

    An unreadable merge.json is a warning (the report goes on without the stations), not an error: the
    DEM is what the report grades.
    """
    f = dem_path.parent / MERGE_JSON
    if dem_path.name not in ("dem.tif", "dem.npz") or not f.is_file():
        return None
    try:
        doc = json.loads(f.read_text())
    except (OSError, ValueError) as err:
        log.warning("%s: not readable JSON (%s); the stations are not shown", f, err)
        return None
    if not isinstance(doc, dict) or not isinstance(doc.get("stations"), list):
        log.warning("%s: no list of stations; the stations are not shown", f)
        return None
    return doc


def boundary_segments(mask: np.ndarray, grid: Grid) -> np.ndarray:
    """(K, 2, 2) the cell edges between ``mask`` (ny, nx; row 0 north) and its complement, in x y."""
    m = np.pad(mask.astype(bool), 1)
    c, y_top = grid.cell_m, grid.y0_m + grid.ny * grid.cell_m
    # Edges between horizontally neighbouring cells are vertical lines at x of the left cell's east side.
    r, q = np.nonzero(m[:, 1:] != m[:, :-1])
    x = grid.x0_m + q * c
    v = np.stack([np.stack([x, y_top - (r - 1) * c], -1), np.stack([x, y_top - r * c], -1)], 1)
    r, q = np.nonzero(m[1:, :] != m[:-1, :])
    y = y_top - r * c
    h = np.stack([np.stack([grid.x0_m + (q - 1) * c, y], -1), np.stack([grid.x0_m + q * c, y], -1)], 1)
    return np.concatenate([v, h]).astype(np.float64)


def _coarse_footprint(valid: np.ndarray, grid: Grid) -> tuple[np.ndarray, Grid]:
    """``valid`` on blocks of about ``OUTLINE_CELL_M`` (a block with any data counts), holes filled."""
    from scipy.ndimage import binary_fill_holes

    k = max(1, round(OUTLINE_CELL_M / grid.cell_m))
    ny, nx = math.ceil(grid.ny / k), math.ceil(grid.nx / k)
    pad = np.zeros((ny * k, nx * k), bool)
    # Padding at the south and east keeps the blocks' north-west corner at the grid's.
    pad[: grid.ny, : grid.nx] = valid
    blocks = pad.reshape(ny, k, nx, k).any(axis=(1, 3))
    y0 = grid.y0_m + grid.ny * grid.cell_m - ny * k * grid.cell_m
    return binary_fill_holes(blocks), Grid(grid.x0_m, y0, k * grid.cell_m, nx, ny)


def _corrected(seg: np.ndarray, station: dict, units_per_m: float = 1.0) -> np.ndarray:
    """Segments moved by the station's correction (merge/correction.py; heading is an azimuth, clockwise).

    The correction's shifts are metres; the segments are in the DEM's units (``units_per_m`` of them per metre)."""
    corr = station.get("correction") or {}
    centre = np.asarray(station.get("centre") or [0.0, 0.0], np.float64)[:2]
    yaw = -math.radians(corr.get("heading_deg") or 0.0)
    shift = units_per_m * np.array([corr.get("dx_m") or 0.0, corr.get("dy_m") or 0.0])
    return rotate_xy(seg - centre, yaw) + centre + shift


def _station_dem(station: dict, merge_dir: Path) -> Path | None:
    p = Path(str(station.get("survey", "")))
    for cand in (p, merge_dir / "stations" / p.name, merge_dir / p):
        if str(p) and (cand / "dem.tif").is_file():
            return cand / "dem.tif"
    return None


def station_outlines(doc: dict, merged: Dem, merge_dir: Path) -> tuple[StationOutline, ...]:
    """Each station of merge.json ``doc`` outlined: its own DEM's footprint, else the merged ``station`` band.

    Parameters
    ----------
    doc : merge.json as read (``read_merge``).
    merged : the merged DEM the report grades.
    merge_dir : the folder of merge.json (a station's survey may be found under ``stations/`` there).
    """
    band = merged.bands.get("station")
    from ..georef import load_crs

    units_per_m = 1.0 / load_crs(merged.crs, "the merged DEM's CRS").metres_per_unit if merged.crs else 1.0
    out = []
    for s in doc["stations"]:
        sid = int(s.get("id", len(out) + 1))
        label = Path(str(s.get("survey", ""))).name or str(s.get("name", sid))
        seg, source = None, None
        dem_path = _station_dem(s, merge_dir)
        if dem_path is not None:
            try:
                d = read_dem(dem_path)
            except Exception as err:  # noqa: BLE001 - any unreadable file: fall back to the band, say so
                log.warning("%s: not readable (%s); outlined by the merged DEM's station band", dem_path, err)
            else:
                mask, g = _coarse_footprint(np.isfinite(d.elevation), d.grid)
                seg, source = _corrected(boundary_segments(mask, g), s, units_per_m), "station dem.tif"
        if seg is None and band is not None:
            mask, g = _coarse_footprint(np.nan_to_num(band, nan=0.0) == sid, merged.grid)
            seg, source = boundary_segments(mask, g), "merged station band"
        if seg is None or not len(seg):
            continue
        centre = seg.reshape(-1, 2).mean(axis=0)
        out.append(StationOutline(sid, label, seg, (float(centre[0]), float(centre[1])), source))
    return tuple(out)


def _stats(d: dict | None) -> dict:
    d = d if isinstance(d, dict) else {}
    return {"median_cm": d.get("median_cm"), "std_cm": d.get("std_cm")}


def stations_summary(doc: dict, merge_json: Path, outlines: tuple[StationOutline, ...]) -> dict:
    """summary.json's ``stations``: the CRS, each station's correction, sigma and residuals (m, deg, cm)."""
    sources = {o.id: o.source for o in outlines}
    stations = []
    for k, s in enumerate(doc["stations"]):
        sid = int(s.get("id", k + 1))
        stations.append(
            {
                "id": sid,
                "name": s.get("name", f"station {sid}"),
                "survey": s.get("survey"),
                "correction": s.get("correction"),
                "correction_sigma": s.get("correction_sigma"),
                "placement_sigma": s.get("placement_sigma"),
                "unobserved": [p for p, v in (s.get("observed") or {}).items() if not v],
                "overlap_m2": s.get("overlap_m2"),
                "checked": s.get("checked"),
                "residual_before": _stats(s.get("residual_before")),
                "residual_after": _stats(s.get("residual_after")),
                "cells": s.get("cells"),
                "outline": sources.get(sid),
            }
        )
    return {
        "merge_json": str(merge_json),
        "crs": doc.get("crs"),
        "crs_name": doc.get("crs_name"),
        "count": len(stations),
        "stations": stations,
        "overlaps": [
            {
                "name": o.get("name"),
                "area_m2": o.get("area_m2"),
                "used": o.get("used"),
                "residual_before": _stats(o.get("residual_before")),
                "residual_after": _stats(o.get("residual_after")),
            }
            for o in doc.get("overlaps") or []
        ],
        "warnings": [str(w) for w in doc.get("warnings") or []],
    }
