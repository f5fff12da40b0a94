"""The survey's edges in site coordinates: the prior read in either frame, the outputs in the site CRS.

The survey works in the vehicle frame (metres, small numbers). A prior that carries a CRS is in site
coordinates and is resampled into the vehicle frame before anything looks at it; a site with a CRS
gets its cloud, DEM and poses in that CRS (north-up grid, the CRS's units), transformed in float64
(docs/formats.md, "Site coordinates").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputDataError
from ..georef import SiteCRS, same_crs
from ..io.dem import Dem, Grid
from ..placement import Placement, units_scale
from ..site import Site
from ..site_frame import apply, grid_covering, invert_similarity, resample_dem, similarity


@dataclass(frozen=True)
class SiteFrame:
    """Where the survey's outputs go: the site CRS and the vehicle's placement in it."""

    crs: SiteCRS
    placement: Placement

    @property
    def units_per_m(self) -> float:
        return units_scale(self.crs)

    @property
    def M_site_vehicle(self) -> np.ndarray:
        """4x4 similarity: vehicle metres to site coordinates."""
        return similarity(self.placement.T_site_vehicle, self.units_per_m)


def prior_in_vehicle_frame(
    prior: Dem, where: str, site: Site, frame: SiteFrame | None, roi: tuple[float, float, float, float] | None
) -> Dem:
    """The prior in the vehicle frame, decided by its own CRS tag; a mix that cannot be resolved is an error.

    ``roi`` (vehicle frame) bounds the resampling of a site-coordinate prior (with a 2 m margin, the
    prior surface's reach); None takes the prior's whole extent.
    """
    if not prior.crs:
        return prior
    if frame is None:
        raise InputDataError(
            f"{where} is in site coordinates ({prior.crs}) but the site {site.root} has no crs: "
            "give a vehicle-frame prior, or the site's crs and T_site_vehicle in site.yaml"
        )
    if not same_crs(prior.crs, frame.crs.text):
        raise InputDataError(
            f"{where} is in {prior.crs} but the site is in {frame.crs.text} ({frame.crs.name}); "
            "reproject the prior or survey it again from this site's scans"
        )
    M_vs = invert_similarity(frame.M_site_vehicle)
    g = prior.grid
    cell = g.cell_m / frame.units_per_m
    if roi is None:
        z = float(np.nanmedian(prior.elevation)) if np.isfinite(prior.elevation).any() else 0.0
        extent = (g.x0_m, g.x0_m + g.nx * g.cell_m, g.y0_m, g.y0_m + g.ny * g.cell_m)
        grid = grid_covering(extent, M_vs, cell, z)
    else:
        margin = 2.0
        grid = Grid.covering(roi[0] - margin, roi[1] + margin, roi[2] - margin, roi[3] + margin, cell)
    tags = dict(prior.tags or {}, resampled_from=f"{where} ({prior.crs})")
    return resample_dem(prior, M_vs, grid, None, tags)


def check_prior_covers(
    prior: Dem, where: str, roi: tuple[float, float, float, float], frame_note: str
) -> None:
    """The vehicle-frame prior must hold data inside the ROI; else say where it is instead of "0 features"."""
    X, Y = prior.grid.centers()
    inside = (X >= roi[0]) & (X <= roi[1]) & (Y >= roi[2]) & (Y <= roi[3])
    ok = np.isfinite(prior.elevation)
    if inside.any() and (ok & inside).any():
        return
    if ok.any():
        x, y = X[ok], Y[ok]
        extent = f"x {x.min():.1f}..{x.max():.1f}, y {y.min():.1f}..{y.max():.1f} m"
    else:
        extent = "no valid cell"
    raise InputDataError(
        f"{where} does not meet the region surveyed (vehicle frame x {roi[0]:.1f}..{roi[1]:.1f}, "
        f"y {roi[2]:.1f}..{roi[3]:.1f} m): it holds {extent} in the vehicle frame ({frame_note}); "
        "is it this site's prior, in this site's frame?"
    )


def site_outputs(
    frame: SiteFrame, points_m: np.ndarray, sigma_z_m: np.ndarray, T_vehicle_left: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense points, their vertical sigmas and the left-camera poses in site coordinates (float64).

    Poses: ``T_site_left`` with the placement's rotation and the translation in the CRS's units (a pose
    keeps a pure rotation; only lengths scale)."""
    k = frame.units_per_m
    pts = apply(frame.M_site_vehicle, points_m)
    T = frame.placement.T_site_vehicle
    T_sl = np.einsum("ij,fjk->fik", T, T_vehicle_left)
    T_sl[:, :3, 3] = apply(frame.M_site_vehicle, T_vehicle_left[:, :3, 3])
    return pts, np.asarray(sigma_z_m, np.float64) * k, T_sl


def site_grid(frame: SiteFrame, roi: tuple[float, float, float, float], cell_m: float, z_m: float) -> Grid:
    """A north-up grid of the site CRS covering the vehicle-frame ROI, cells of ``cell_m`` metres."""
    return grid_covering(roi, frame.M_site_vehicle, cell_m * frame.units_per_m, z_m)


@dataclass(frozen=True)
class OutputCloud:
    """The survey's results in the frame they are written in (site coordinates when placed)."""

    points: np.ndarray
    """(N, 3) dense cloud: site coordinates (CRS units) or vehicle frame (m)."""
    sigma_z: np.ndarray
    """(N,) vertical 1-sigma in the same units."""
    dem: Dem
    """The gridded cloud (north-up grid of the same frame; CRS tag when in site coordinates)."""
    T_left: np.ndarray
    """(F, 4, 4) left-camera poses in the same frame (translation in its units)."""
    frame: dict
    """survey.json's record of the frame: ``coordinates`` (vehicle or site), ``crs``, ``units``,
    ``placement``, ``prior_frame``."""


def output_cloud(
    inputs, points_m: np.ndarray, sigma_z_m: np.ndarray, T_vehicle_left: np.ndarray
) -> OutputCloud:
    """Grid the dense points into the survey's DEM, in site coordinates when the site is placed in a CRS."""
    from .gridding import grid_points

    roi, cell = inputs.roi, inputs.config.cell_m
    f = inputs.site_frame
    if f is None:
        dem = grid_points(points_m, sigma_z_m, Grid.covering(roi[0], roi[1], roi[2], roi[3], cell))
        rec = {
            "coordinates": "vehicle",
            "crs": None,
            "units": "metre",
            "placement": None,
            "prior_frame": inputs.prior_frame,
        }
        return OutputCloud(points_m, sigma_z_m, dem, T_vehicle_left, rec)
    pts, sz, T = site_outputs(f, points_m, sigma_z_m, T_vehicle_left)
    z = float(np.median(points_m[:, 2])) if len(points_m) else 0.0
    d = grid_points(pts, sz, site_grid(f, roi, cell, z))
    dem = Dem(d.grid, d.bands, f.crs.text, {"units": f.crs.units_note})
    rec = {
        "coordinates": "site",
        "crs": f.crs.text,
        "crs_name": f.crs.name,
        "units": f.crs.units_note,
        "placement": f.placement.summary(),
        "prior_frame": inputs.prior_frame,
    }
    return OutputCloud(pts, sz, dem, T, rec)


def dem_cells_xy(
    frame: SiteFrame | None, roi: tuple[float, float, float, float], cell_m: float, surface
) -> np.ndarray:
    """(M, 2) vehicle-frame centres of the output DEM's cells: the dense step plans one patch per cell.

    In the vehicle frame the cells of the ROI's grid. In site coordinates the site grid's cells
    (``site_grid``) over the ROI, each centre carried to the vehicle frame onto the prior ``surface``
    (a fixed-point search: with a tilt the vehicle xy under a site cell depends on the height), so that
    a turned grid gets a point in each of its cells instead of sampling the vehicle grid's.
    """
    if frame is None:
        X, Y = Grid.covering(roi[0], roi[1], roi[2], roi[3], cell_m).centers()
        return np.c_[X.ravel(), Y.ravel()]
    M_vs = invert_similarity(frame.M_site_vehicle)
    cx, cy = (roi[0] + roi[1]) / 2, (roi[2] + roi[3]) / 2
    z0 = float(surface.height(np.array([cx]), np.array([cy]))[0])
    z0 = z0 if np.isfinite(z0) else 0.0
    E, N = site_grid(frame, roi, cell_m, z0).centers()
    E, N = E.ravel(), N.ravel()
    # The site height of each cell's surface point: start at the ROI centre's, then follow the surface.
    H = np.full(E.shape, apply(frame.M_site_vehicle, np.array([[cx, cy, z0]]))[0, 2])
    for _ in range(4):
        v = apply(M_vs, np.c_[E, N, H])
        zv = surface.height(v[:, 0], v[:, 1])
        zv = np.where(np.isfinite(zv), zv, v[:, 2])
        H = apply(frame.M_site_vehicle, np.c_[v[:, 0], v[:, 1], zv])[:, 2]
    v = apply(M_vs, np.c_[E, N, H])
    inside = (v[:, 0] >= roi[0]) & (v[:, 0] <= roi[1]) & (v[:, 1] >= roi[2]) & (v[:, 1] <= roi[3])
    return v[inside, :2]
