"""Reading and checking station surveys: one ``Station`` per survey folder, all in one site CRS.

A survey folder (``inspect survey``'s output) holds dem.tif (bands elevation, sigma, count), cloud.las
and survey.json. Merging needs site coordinates: a DEM or cloud without a CRS is in the vehicle frame
(docs/formats.md, "Which frame a file is in") and is refused, naming the file. survey.json's
``placement`` (``Placement.summary()``) gives the station's centre (``origin``) and the sigmas of its
placement; without it the sigmas are ``MergeConfig``'s defaults and the centre the DEM's centroid.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputDataError, SchemaError
from ..georef import SiteCRS, load_crs, same_crs
from ..io.dem import Dem, read_dem
from .config import MergeConfig

log = logging.getLogger(__name__)

FILES = ("dem.tif", "cloud.las", "survey.json")
"""What a survey folder holds, as far as merging is concerned."""

PARAMETERS = ("dx", "dy", "dz", "heading")
"""A station's correction, in this order everywhere: shifts along easting, northing, height; heading."""


@dataclass(frozen=True)
class Station:
    """One station's survey, checked, with its placement prior in the CRS's units."""

    id: int
    """1-based number, in the order given; the merged DEM's ``station`` band and the cloud's point_source_id."""
    folder: Path
    dem: Dem
    """dem.tif in site coordinates (elevation, sigma and count; count 1 where the file has none)."""
    cloud_las: Path
    crs: SiteCRS
    centre_xy: np.ndarray
    """(2,) easting, northing the heading correction turns about, site units."""
    centre_source: str
    """``placement.origin`` (survey.json) or ``dem centroid``."""
    prior_sigma: np.ndarray
    """(4,) 1-sigma of the placement: horizontal per axis and vertical in site units, heading in radians."""
    sigma_source: str
    """``survey.json``, ``MergeConfig defaults`` or ``survey.json and MergeConfig defaults``."""
    placement: dict | None
    """survey.json's ``placement`` record as written, None when it has none."""

    @property
    def name(self) -> str:
        return f"station {self.id} ({self.folder})"


def _read_json(path: Path) -> dict:
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputDataError(f"{path}: not readable JSON ({err})") from err
    if not isinstance(d, dict):
        raise SchemaError(f"{path}: expected a JSON object, got {type(d).__name__}")
    return d


def _number(v, where: str) -> float:
    """A finite number, or NaN for null/NaN (not stated); anything else is an error naming ``where``."""
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise SchemaError(f"{where}: expected a number, got {v!r}")
    return float(v)


def _cloud_crs(path: Path, dem_crs: SiteCRS) -> None:
    import laspy
    from laspy.errors import LaspyException
    from pyproj.exceptions import CRSError

    try:
        with laspy.open(str(path)) as f:
            crs = f.header.parse_crs()
    except (LaspyException, OSError, ValueError, CRSError) as err:
        raise InputDataError(f"{path}: not a readable LAS file ({err})") from err
    if crs is None:
        raise InputDataError(
            f"{path} carries no CRS: it is in the vehicle frame, and merging needs station surveys in "
            "site coordinates (survey a site whose site.yaml has a crs)"
        )
    cloud = load_crs(crs.to_wkt(), str(path))
    if not same_crs(cloud, dem_crs):
        raise InputDataError(f"{path} is in {cloud.text} ({cloud.name}) but its dem.tif in {dem_crs.text}")


def read_station(folder: str | Path, station_id: int, config: MergeConfig) -> Station:
    """Read and check one survey folder.

    Parameters
    ----------
    folder : the survey folder (dem.tif, cloud.las, survey.json).
    station_id : its 1-based number.
    config : the default sigmas for a survey.json without a placement.

    Raises
    ------
    InputDataError
        The folder is not a survey folder, a file is unreadable, or something is not in site coordinates.
    """
    folder = Path(folder)
    if not folder.is_dir():
        what = "a file" if folder.exists() else "no such folder"
        raise InputDataError(
            f"{folder}: not a survey folder ({what}); expected one holding {', '.join(FILES)}"
        )
    missing = [f for f in FILES if not (folder / f).is_file()]
    if missing:
        raise InputDataError(
            f"{folder}: not a survey folder: no {', '.join(missing)} (a survey folder holds {', '.join(FILES)}, "
            "as `inspect survey` writes them)"
        )
    dem_path = folder / "dem.tif"
    dem = read_dem(dem_path)
    if dem.crs is None:
        raise InputDataError(
            f"{dem_path} carries no CRS: it is in the vehicle frame, and merging needs station surveys in "
            "site coordinates (survey a site whose site.yaml has a crs)"
        )
    crs = load_crs(dem.crs, str(dem_path))
    for band in ("elevation", "sigma"):
        if band not in dem.bands:
            raise InputDataError(f"{dem_path}: no '{band}' band (has: {', '.join(dem.bands)})")
    z = dem.bands["elevation"]
    valid = np.isfinite(z) & np.isfinite(dem.bands["sigma"]) & (dem.bands["sigma"] > 0)
    if not valid.any():
        raise InputDataError(f"{dem_path}: no cell holds both an elevation and a positive sigma")
    bands = {
        "elevation": np.where(valid, z, np.nan),
        "sigma": np.where(valid, dem.bands["sigma"], np.nan),
        "count": np.where(valid, dem.bands.get("count", np.ones_like(z)), np.nan),
    }
    dem = Dem(dem.grid, bands, crs.text, dem.tags)

    json_path = folder / "survey.json"
    summary = _read_json(json_path)
    stated = summary.get("crs")
    if stated is not None:
        said = load_crs(stated, f"{json_path} crs")
        if not same_crs(said, crs):
            raise InputDataError(f"{json_path} gives crs {said.text} but {dem_path} carries {crs.text}")
    _cloud_crs(folder / "cloud.las", crs)

    placement = summary.get("placement")
    if placement is not None and not isinstance(placement, dict):
        raise SchemaError(
            f"{json_path}: placement must be a mapping (Placement.summary()), got {placement!r}"
        )
    sig = placement.get("sigma") if placement else None
    if sig is not None and not isinstance(sig, dict):
        raise SchemaError(f"{json_path}: placement.sigma must be a mapping, got {sig!r}")
    sig = sig or {}
    stated_sigma = [
        _number(sig.get(k), f"{json_path} placement.sigma.{k}")
        for k in ("horizontal_m", "vertical_m", "heading_deg")
    ]
    defaults = [
        config.default_sigma_horizontal_m,
        config.default_sigma_vertical_m,
        config.default_sigma_heading_deg,
    ]
    for k, v in zip(("horizontal_m", "vertical_m", "heading_deg"), stated_sigma, strict=True):
        if math.isfinite(v) and v <= 0:
            raise SchemaError(f"{json_path}: placement.sigma.{k} must be > 0, got {v}")
    used = [v if math.isfinite(v) else d for v, d in zip(stated_sigma, defaults, strict=True)]
    n_stated = sum(math.isfinite(v) for v in stated_sigma)
    sigma_source = (
        "survey.json"
        if n_stated == 3
        else "MergeConfig defaults"
        if n_stated == 0
        else "survey.json and MergeConfig defaults"
    )
    h = used[0] / crs.metres_per_unit
    v = used[1] / crs.metres_per_vertical_unit
    prior_sigma = np.array([h, h, v, math.radians(used[2])])

    origin = placement.get("origin") if placement else None
    if origin is not None:
        if not isinstance(origin, list) or len(origin) != 3:
            raise SchemaError(f"{json_path}: placement.origin must be [E, N, H], got {origin!r}")
        o = [_number(x, f"{json_path} placement.origin") for x in origin]
        if not all(math.isfinite(x) for x in o):
            raise SchemaError(f"{json_path}: placement.origin must be three finite numbers, got {origin!r}")
        centre, centre_source = np.array(o[:2]), "placement.origin"
    else:
        X, Y = dem.grid.centers()
        centre, centre_source = np.array([X[valid].mean(), Y[valid].mean()]), "dem centroid"
    return Station(
        station_id,
        folder,
        dem,
        folder / "cloud.las",
        crs,
        centre,
        centre_source,
        prior_sigma,
        sigma_source,
        placement,
    )


def read_stations(folders: list[str | Path] | tuple[str | Path, ...], config: MergeConfig) -> list[Station]:
    """Read every survey folder and check that they share one CRS and none is given twice."""
    if not folders:
        raise InputDataError("no survey folder given: merging needs at least one")
    seen: dict[Path, Path] = {}
    for f in folders:
        key = Path(f).resolve()
        if key in seen:
            raise InputDataError(f"{f}: survey folder given twice (also as {seen[key]})")
        seen[key] = Path(f)
    stations = [read_station(f, k + 1, config) for k, f in enumerate(folders)]
    first = stations[0]
    for s in stations[1:]:
        if not same_crs(s.crs, first.crs):
            raise InputDataError(
                f"{s.folder / 'dem.tif'} is in {s.crs.text} ({s.crs.name}) but {first.folder / 'dem.tif'} "
                f"in {first.crs.text} ({first.crs.name}): stations must share one site CRS"
            )
    return stations
