"""A prior that is not a measurement: the design, a plane, a previous survey, for a rig without LiDAR.

The survey seeds every KLT track from its prior and drops points far from it (``prior_gate_m``, 0.5 m):
right for the LiDAR prior of the same ground, wrong for a guess. The design as prior is exactly the
surface the remaining cut stands above: gated at 0.5 m, a cut 60 cm above the design loses its points
(measured on samples/tiny-site with the design lowered by 0.6 m: 9 dense points, an error) and at 1 m what
survives is mismatches (13 points, 61 cm off, exit 0). So a guess prior is surveyed coarse to fine:

1. a first pass with the gate widened to ``guess_gate_m`` (2 m), seeded by the guess: its DEM is a
   measurement where it has cells (tracked and triangulated, cm-level, if sparser than it should be);
2. a refined prior: the guess corrected by (first pass - guess), interpolated between the first pass's
   cells and extended to the nearest outside them (scipy's griddata), with the first pass's sigma where it
   has cells and ``GUESS_SIGMA_M`` elsewhere;
3. the survey proper, seeded by the refined prior with the normal gate.

On the tiny sample with the design lowered by 1 m: the first pass 0.74 cm median |error|, 4.5 cm std,
13 % coverage; the second 0.55 / 0.89 cm, 28.5 % (the LiDAR prior: 0.54 / 0.87 cm, 28.8 %).
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import InputDataError, ParameterError
from ..io.dem import Dem, Grid

log = logging.getLogger(__name__)

PRIOR_KINDS = ("auto", "measured", "guess")
"""``measured``: a LiDAR prior of this ground; ``guess``: anything else; ``auto``: decided by the DEM's tags."""

GUESS_SIGMA_M = 0.5
"""The sigma a guess prior's cells carry (a design is typically tens of cm from the ground before the
last pass of the bucket); only what ``PriorSurface`` and the reports read."""

MARGIN_M = 2.0
"""A design prior covers the ROI and this much around it (the prior surface's reach for ray casts)."""


def prior_kind_of(dem: Dem, kind: str = "auto") -> tuple[str, str]:
    """``measured`` or ``guess`` for ``dem`` and why.

    ``auto``: a DEM made by ``inspect prior`` (tag ``stage: prior``) is a measurement of this ground;
    a previous survey (``source: inspect survey``) was of the ground before the last cut, and any
    other DEM (a design raster, a terrain model from elsewhere) is taken as a guess: surveying a
    measured prior coarse to fine only costs a second pass, treating a guess as measured loses the cut.
    """
    if kind not in PRIOR_KINDS:
        raise ParameterError(f"`prior_kind` {kind!r}: choose one of {', '.join(PRIOR_KINDS)}", "prior_kind")
    if kind != "auto":
        return kind, "as given"
    tags = dem.tags or {}
    if tags.get("stage") == "prior":
        return "measured", "a LiDAR prior (inspect prior)"
    if tags.get("source") == "inspect survey":
        return "guess", "a previous survey (the ground before the last cut)"
    if tags.get("prior_kind") == "guess":
        return "guess", str(tags.get("prior_source", "a guess"))
    return "guess", "not made by inspect prior"


def design_prior(
    surface, site, rig, roi: tuple[float, float, float, float] | None, cell_m: float = 0.1
) -> Dem:
    """The design surface (``inspect_cli.design.Surface``) as a guess prior covering ``roi`` (vehicle frame).

    In the site's CRS when the site has one (the survey resamples it into the vehicle frame, as any
    site-coordinate prior), else in the vehicle frame. Coordinates of a design are metres (feet are
    converted on import); a site in feet gets its grid in feet.
    """
    from ..georef import same_crs
    from ..site_frame import grid_covering

    where = f"design {surface.path}"
    roi = roi if roi is not None else site.roi_vehicle_m
    if roi is None:
        raise InputDataError(
            f"{where} as prior: the design has no extent of its own to survey; give the region (`roi`) or "
            f"roi_vehicle_m in {site.root / 'site.yaml'}"
        )
    box = (roi[0] - MARGIN_M, roi[1] + MARGIN_M, roi[2] - MARGIN_M, roi[3] + MARGIN_M)
    crs = site.site_crs
    if surface.crs and crs is None:
        raise InputDataError(
            f"{where} is in {surface.crs} but the site {site.root} is in the vehicle frame (no crs): give the site its "
            "crs and T_site_vehicle (or GNSS) in site.yaml, or a design in the vehicle frame"
        )
    if surface.crs and crs is not None and not same_crs(surface.crs, crs.text):
        raise InputDataError(
            f"{where} is in {surface.crs} but the site is in {crs.text}: reproject the design"
        )
    tags = {"prior_kind": "guess", "prior_source": f"design {Path(surface.path).name}", "frame": "vehicle"}
    if crs is None:
        grid = Grid.covering(*box, cell_m)
        z = surface.sample_grid(grid)
        dem_crs = None
    else:
        from ..placement import placement_of
        from .site_coords import SiteFrame

        frame = SiteFrame(crs, placement_of(site, rig))
        kh, kv = crs.metres_per_unit, crs.metres_per_vertical_unit
        if surface.is_plane:  # a plane: spec is in the site's units, as the report reads it (docs/report.md)
            x0, y0, z0, gx, gy = surface.plane
            surface = replace(surface, plane=(x0 * kh, y0 * kh, z0 * kv, gx * kv / kh, gy * kv / kh))
        grid = grid_covering(box, frame.M_site_vehicle, cell_m / kh)
        # The design is in metres (converted on import): sample it on the same grid scaled to metres.
        metric = Grid(grid.x0_m * kh, grid.y0_m * kh, grid.cell_m * kh, grid.nx, grid.ny)
        z = surface.sample_grid(metric) / kv
        dem_crs, tags["frame"] = crs.text, crs.text
    if not np.isfinite(z).any():
        raise InputDataError(
            f"{where} does not cover the region surveyed (vehicle x {roi[0]:g}..{roi[1]:g}, y {roi[2]:g}..{roi[3]:g} m): "
            "is it the design of this site, in the site's coordinates?"
        )
    sigma = np.where(np.isfinite(z), GUESS_SIGMA_M, np.nan)
    return Dem(grid, {"elevation": z, "sigma": sigma}, dem_crs, tags)


def refined_prior(guess: Dem, first: Dem) -> tuple[Dem, dict]:
    """The guess corrected by the first pass's DEM (both in the same frame), and what the pass found.

    Returns the refined prior on the guess's grid and ``{offset_median_m, offset_p5_m, offset_p95_m,
    cells_measured}``: how far the ground stood from the guess where the first pass measured it.
    """
    from scipy.interpolate import griddata

    gx, gy = guess.grid.centers()
    fx, fy = first.grid.centers()
    ok = np.isfinite(first.elevation)
    if ok.sum() < 3:
        raise InputDataError("the first pass over the guess prior measured fewer than 3 cells")
    # First-pass heights on the guess's grid (linear inside their hull), then the correction to the guess
    # continued to the nearest outside: the ground beyond the measured cells follows the guess's shape.
    z1 = griddata((fx[ok], fy[ok]), first.elevation[ok], (gx, gy), method="linear")
    corr = z1 - guess.elevation
    have = np.isfinite(corr)
    if not have.any():
        raise InputDataError("the first pass over the guess prior does not overlap the guess")
    corr_all = griddata((gx[have], gy[have]), corr[have], (gx, gy), method="nearest")
    z = guess.elevation + corr_all
    s1 = first.bands.get("sigma")
    sig1 = (
        griddata((fx[ok], fy[ok]), s1[ok], (gx, gy), method="nearest")
        if s1 is not None
        else np.full(gx.shape, 0.02)
    )
    sigma = np.where(have, sig1, GUESS_SIGMA_M)
    tags = dict(guess.tags or {}, prior_kind="refined", frame=guess.crs or "vehicle")
    d = corr[have]
    found = {
        "offset_median_m": float(np.median(d)),
        "offset_p5_m": float(np.percentile(d, 5)),
        "offset_p95_m": float(np.percentile(d, 95)),
        "cells_measured": int(ok.sum()),
    }
    return Dem(guess.grid, {"elevation": z, "sigma": sigma}, guess.crs, tags), found
