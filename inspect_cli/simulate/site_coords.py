"""A simulated site in a CRS: the true placement, site.yaml's erroneous one, and the outputs moved to site coordinates.

The simulation itself runs in the vehicle frame; only its outputs are moved, in float64, by the
similarity ``M_site_vehicle = [k R | t]`` of the true ``T_site_vehicle`` (``k`` = site units per metre):
the design TIN's vertices, and the truth DEMs resampled onto a north-up site grid (inspect_cli/site_frame.py).

Every random draw of a georeferenced site comes from its own generator, ``default_rng([seed,
GEOREF_STREAM])``, in a fixed order (antenna mount, site.yaml's placement error, then the fixes), so a
site with a CRS has the same images, readings and scans as one without, and a zero error scale
changes no draw.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml

from ..geometry import make_T, rot_z
from ..georef import SiteCRS, T_site_vehicle_from, load_crs
from ..io.dem import Dem
from ..landxml import linear_unit_for, write_landxml
from ..placement import units_scale
from ..rig import atomic_write_text
from ..site_frame import apply, grid_covering, resample_dem, similarity
from . import rigs
from .config import GeorefConfig

GEOREF_STREAM = 14
"""Second word of the georeferenced draws' seed (issue 14): ``default_rng([seed, GEOREF_STREAM])``."""


@dataclass(frozen=True)
class SitePlacement:
    """Where the simulated vehicle truly stands, what site.yaml says, and the antenna mount."""

    crs: SiteCRS
    T_site_vehicle: np.ndarray
    """4x4, the true placement: vehicle metres to site units after scaling (placement.site_from_vehicle)."""
    T_site_vehicle_stated: np.ndarray
    """4x4, site.yaml's: the true one with a random horizontal, vertical and azimuth error, same tilt."""
    stated_error: dict
    """The error drawn for site.yaml: ``easting_m``, ``northing_m``, ``height_m``, ``heading_deg``."""
    T_cabin_gnss_nominal: np.ndarray
    """4x4, the CAD antenna frame (rig.yaml)."""
    T_cabin_gnss: np.ndarray
    """4x4, the true antenna frame (truth/rig.yaml)."""

    @property
    def units_per_m(self) -> float:
        return units_scale(self.crs)

    @property
    def M_site_vehicle(self) -> np.ndarray:
        """The true similarity from vehicle metres to site coordinates."""
        return similarity(self.T_site_vehicle, self.units_per_m)


def draw_placement(geo: GeorefConfig, rng: np.random.Generator) -> SitePlacement:
    """The true placement from ``geo.site_origin`` and ``tilt_deg``, site.yaml's placement and the antenna mount.

    Draws, in this order: the antenna mount's 4 errors, then site.yaml's 4 (each scaled by
    ``placement_error`` after the draw).
    """
    crs = load_crs(geo.crs, "GeorefConfig.crs")
    k = geo.placement_error
    E, N, H, azimuth = geo.site_origin
    T_true = T_site_vehicle_from(E, N, H, azimuth, *geo.tilt_deg)
    T_cg = rigs.true_T_cabin_gnss(
        k * geo.antenna_lever_arm_sigma_m, k * geo.antenna_heading_offset_sigma_deg, rng
    )
    d = rng.normal(size=4) * k
    err = {
        "easting_m": float(d[0] * geo.placement_sigma_horizontal_m),
        "northing_m": float(d[1] * geo.placement_sigma_horizontal_m),
        "height_m": float(d[2] * geo.placement_sigma_vertical_m),
        "heading_deg": float(d[3] * geo.placement_sigma_heading_deg),
    }
    # A turn about the site's vertical through the vehicle origin: the tilt stays the true one, and the
    # azimuth of the x axis grows by heading_deg (clockwise).
    R = rot_z(-math.radians(err["heading_deg"])) @ T_true[:3, :3]
    dt = np.array([err["easting_m"], err["northing_m"], err["height_m"]]) * units_scale(crs)
    T_stated = make_T(R, T_true[:3, 3] + dt)
    return SitePlacement(crs, T_true, T_stated, err, rigs.nominal_T_cabin_gnss(), T_cg)


def _matrix(T: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in T]


def site_yaml_keys(geo: GeorefConfig, placement: SitePlacement) -> dict:
    """site.yaml's ``crs``, ``T_site_vehicle`` (the stated one) and ``T_site_vehicle_sigma``.

    The sigmas are the nominal ones whatever ``placement_error`` (as gnss.csv's), so that a site without
    errors still weighs its placement as a real one would.
    """
    return {
        "crs": placement.crs.text,
        # Python floats are dumped with repr (17 digits): 1e-9 m at northing 6,580,000.
        "T_site_vehicle": _matrix(placement.T_site_vehicle_stated),
        "T_site_vehicle_sigma": {
            "horizontal_m": geo.placement_sigma_horizontal_m,
            "vertical_m": geo.placement_sigma_vertical_m,
            "heading_deg": geo.placement_sigma_heading_deg,
        },
    }


def write_design(path: Path, name: str, V: np.ndarray, F: np.ndarray, placement: SitePlacement) -> Path:
    """The design TIN (vehicle-frame vertices ``V`` (N, 3), faces ``F``) as LandXML in site coordinates."""
    crs = placement.crs
    epsg = crs.text if crs.text.upper().startswith("EPSG:") else None
    return write_landxml(
        path,
        {name: (apply(placement.M_site_vehicle, V), F)},
        linear_unit=linear_unit_for(crs.metres_per_unit),
        crs=epsg,
    )


def site_dem(dem: Dem, placement: SitePlacement) -> Dem:
    """A vehicle-frame DEM resampled onto a north-up site grid covering it, same cell size (in site units)."""
    g = dem.grid
    roi = (g.x0_m, g.x0_m + g.nx * g.cell_m, g.y0_m, g.y0_m + g.ny * g.cell_m)
    M = placement.M_site_vehicle
    grid = grid_covering(roi, M, g.cell_m * placement.units_per_m)
    # Cells beyond the source carry NaN through resample_dem's search, whose index casts then warn.
    with np.errstate(invalid="ignore"):
        return resample_dem(dem, M, grid, placement.crs.text, tags=dem.tags)


def write_truth_placement(path: Path, geo: GeorefConfig, placement: SitePlacement, gnss: dict) -> Path:
    """truth/placement.yaml: the true placement and antenna mount, the CRS, and the error settings used."""
    c = placement.crs
    doc = {
        "crs": c.text,
        "crs_name": c.name,
        "units": {
            "horizontal": c.horizontal_unit,
            "vertical": c.vertical_unit,
            "per_metre": placement.units_per_m,
        },
        "site_origin": [float(v) for v in geo.site_origin],
        "tilt_deg": [float(v) for v in geo.tilt_deg],
        "T_site_vehicle": _matrix(placement.T_site_vehicle),
        "T_cabin_gnss": _matrix(placement.T_cabin_gnss),
        "T_cabin_gnss_nominal": _matrix(placement.T_cabin_gnss_nominal),
        "gnss_baseline_m": rigs.GNSS_BASELINE_M,
        "site_yaml_error": dict(placement.stated_error),
        "gnss": gnss,
        "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(geo).items()},
    }
    atomic_write_text(
        path,
        "# the true placement of a simulated site, see docs/formats.md\n"
        + yaml.safe_dump(doc, sort_keys=False),
    )
    return path
