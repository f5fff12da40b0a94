"""GNSS fixes and headings in the site CRS: survey/gnss.csv (docs/formats.md).

NavSatFix gives WGS 84 latitude, longitude and ellipsoidal height with an ENU covariance (m2); the Imu
heading gives an ENU yaw (REP 103: counter-clockwise from east). The outputs are in the site's projected
CRS and its units: easting, northing, height, and heading_deg as a grid azimuth (clockwise from grid
north): true azimuth = 90 deg - yaw, grid azimuth = true azimuth - meridian convergence (pyproj's
``Proj.get_factors``, negative west of the central meridian in the north). Sigmas turn with the
convergence and scale with the point scale factor k, as the coordinates do.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ParameterError, SchemaError
from ..georef import SiteCRS, load_crs
from ..io.gnss import read_gnss as read_site_gnss
from ..io.tables import Table
from .collect import Series
from .sync import interpolate, interpolate_angle

log = logging.getLogger(__name__)

FIX_RTK = 2
"""NavSatStatus STATUS_GBAS_FIX: ground-based augmentation, i.e. RTK on a machine."""
FIX_NAMES = {-1: "no fix", 0: "fix", 1: "SBAS", 2: "RTK (GBAS)"}


def site_crs(name: str) -> SiteCRS:
    """The checked projected CRS ``name`` of the outputs (``georef.load_crs``); a geographic (degree) CRS is refused."""
    try:
        return load_crs(name, "crs")
    except SchemaError as err:
        raise ParameterError(str(err)) from err


@dataclass(frozen=True)
class GnssTrack:
    """Fixes in the site CRS, one row per NavSatFix."""

    t_ns: np.ndarray
    """``(N,)`` header stamps, ns since the epoch."""
    easting: np.ndarray
    northing: np.ndarray
    height: np.ndarray
    """Ellipsoidal, or orthometric (ellipsoidal - N) with a geoid separation; CRS units."""
    heading_deg: np.ndarray
    """Grid azimuth, clockwise from grid north, [0, 360); NaN without a heading within the gap limit."""
    fix: np.ndarray
    """NavSatStatus: -1 no fix, 0 fix, 1 SBAS, 2 GBAS (RTK)."""
    sigma_easting: np.ndarray
    sigma_northing: np.ndarray
    sigma_height: np.ndarray
    sigma_heading_deg: np.ndarray
    warnings: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def rows(self, origin_ns: int, keep: np.ndarray | None = None) -> list[list]:
        """Rows of survey/gnss.csv with ``timestamp_s`` relative to ``origin_ns``."""
        idx = np.flatnonzero(keep) if keep is not None else np.arange(len(self))
        cols = (
            self.easting,
            self.northing,
            self.height,
            self.heading_deg,
            self.fix,
            self.sigma_easting,
            self.sigma_northing,
            self.sigma_height,
            self.sigma_heading_deg,
        )
        kind = ["coordinate"] * 3 + ["value", "integer"] + ["value"] * 4
        return [
            [
                (int(self.t_ns[i]) - origin_ns) / 1e9,
                *(_cell(c, i, k) for c, k in zip(cols, kind, strict=True)),
            ]
            for i in idx
        ]


def _cell(col: np.ndarray, i: int, kind: str):
    if kind == "integer":
        return int(col[i])
    # Northings reach 10**7: nine significant digits would round them to centimetres; keep 0.1 mm.
    return f"{col[i]:.4f}" if kind == "coordinate" and np.isfinite(col[i]) else float(col[i])


def project_fixes(
    fixes: Series,
    headings: Series | None,
    crs: SiteCRS,
    geoid_separation_m: float | None,
    max_gap_ns: int,
) -> GnssTrack:
    """NavSatFix (and Imu heading) streams to a GnssTrack in ``crs``; warnings for non-RTK fixes and ellipsoidal heights."""
    v = fixes.values
    status = v["status"]
    ok = status >= 0
    lat, lon = v["lat_deg"], v["lon_deg"]
    e = np.full(lat.size, np.nan)
    n = np.full(lat.size, np.nan)
    sig = np.full((lat.size, 3), np.nan)
    gamma = np.full(lat.size, np.nan)
    if ok.any():
        e[ok], n[ok] = crs.grid_from_wgs84(lat[ok], lon[ok])
        J = crs.grid_jacobian(lat[ok], lon[ok])
        C = v["cov_enu_m2"][ok]
        C_grid = J @ C[:, :2, :2] @ np.swapaxes(J, 1, 2)
        sig[ok, 0] = np.sqrt(C_grid[:, 0, 0])
        sig[ok, 1] = np.sqrt(C_grid[:, 1, 1])
        sig[ok, 2] = np.sqrt(C[:, 2, 2]) / crs.metres_per_unit
        gamma[ok] = crs.projection_factors(lat[ok], lon[ok])[0]
    h = v["height_m"] - (geoid_separation_m or 0.0)
    h = np.where(ok, h / crs.metres_per_unit, np.nan)
    warnings = []
    if geoid_separation_m is None:
        warnings.append(
            f"topic {fixes.topic}: heights are ellipsoidal (WGS 84); give gnss.geoid_separation_m for orthometric ones"
        )
    bad = int(np.count_nonzero(status != FIX_RTK))
    if bad:
        kinds = ", ".join(
            f"{int(np.count_nonzero(status == s))} {FIX_NAMES[s]}" for s in (-1, 0, 1) if np.any(status == s)
        )
        warnings.append(
            f"topic {fixes.topic}: {bad} of {status.size} fixes are not RTK ({kinds}): metre-level positions, not centimetre"
        )
    heading = np.full(lat.size, np.nan)
    sig_heading = np.full(lat.size, np.nan)
    if headings is not None:
        yaw, hok = interpolate_angle(
            headings.stamps_ns, headings.values["yaw_enu_rad"], fixes.stamps_ns, max_gap_ns
        )
        var, _ = interpolate(headings.stamps_ns, headings.values["var_rad2"], fixes.stamps_ns, max_gap_ns)
        true_az = 90.0 - np.degrees(yaw)
        heading = np.where(hok & ok, np.mod(true_az - gamma, 360.0), np.nan)
        sig_heading = np.where(hok & ok, np.degrees(np.sqrt(var)), np.nan)
        missing = int(np.count_nonzero(~hok & ok))
        if missing:
            warnings.append(
                f"topic {headings.topic}: no heading within {max_gap_ns / 1e9:g} s of {missing} fixes (heading_deg NaN there)"
            )
    for w in warnings:
        log.warning(w)
    return GnssTrack(
        t_ns=fixes.stamps_ns,
        easting=e,
        northing=n,
        height=h,
        heading_deg=heading,
        fix=status,
        sigma_easting=sig[:, 0],
        sigma_northing=sig[:, 1],
        sigma_height=sig[:, 2],
        sigma_heading_deg=sig_heading,
        warnings=tuple(warnings),
    )


def at_times(track: GnssTrack, t_ns: np.ndarray, max_gap_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Easting and northing ``(M, 2)`` of the fixes (no-fix rows skipped) interpolated to ``t_ns``, and where that was allowed."""
    good = np.isfinite(track.easting)
    return interpolate(
        track.t_ns[good], np.stack([track.easting[good], track.northing[good]], 1), t_ns, max_gap_ns
    )


# NavSatStatus of each fix word of gnss.csv (ROS cannot say RTK fixed or float: both are GBAS).
_STATUS = {"rtk_fixed": 2, "rtk_float": 2, "dgps": 2, "gbas": 2, "sbas": 1, "single": 0, "none": -1}


def read_gnss(path) -> Table:
    """survey/gnss.csv (read and checked by inspect_cli/io/gnss.py) as its columns, ``fix`` as ROS
    NavSatStatus codes: the view the export converts back to messages."""
    g = read_site_gnss(path)
    columns = {
        "timestamp_s": g.t_s,
        "easting": g.enh[:, 0],
        "northing": g.enh[:, 1],
        "height": g.enh[:, 2],
        "heading_deg": g.heading_deg,
        "fix": np.array([_STATUS[f] for f in g.fix]),
        "sigma_easting": g.sigma_enh[:, 0],
        "sigma_northing": g.sigma_enh[:, 1],
        "sigma_height": g.sigma_enh[:, 2],
        "sigma_heading_deg": g.sigma_heading_deg,
    }
    return Table(Path(path), columns)


def gnss_meta(crs: SiteCRS, geoid_separation_m: float | None, sweep=None) -> dict:
    """site.yaml's ``gnss`` entry: what survey/gnss.csv's coordinates are, and the sweep's swing axis when found.

    ``sweep`` is an ingest/stations.py Sweep (in metres) or None.
    """
    d = {
        "file": "survey/gnss.csv",
        "crs": crs.text,
        "units": crs.horizontal_unit,
        "heights": "ellipsoidal" if geoid_separation_m is None else "orthometric",
        "geoid_separation_m": geoid_separation_m,
    }
    if sweep is not None and sweep.swing_axis_en is not None:
        d["swing_axis"] = {
            "easting": sweep.swing_axis_en[0] / crs.metres_per_unit,
            "northing": sweep.swing_axis_en[1] / crs.metres_per_unit,
            "antenna_radius": sweep.antenna_radius / crs.metres_per_unit,
            "fit_rms": sweep.residual_rms / crs.metres_per_unit,
        }
    return d
