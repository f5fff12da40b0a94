"""The numbers of a report: deviation grid, classes, statistics, volumes, hotspots, sections, checkpoints.

Pure numpy/scipy on whole grids; no plotting and no file writing here (see render.py and run.py).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..control import swapped_hint
from ..design import Surface
from ..errors import InputDataError, ParameterError
from ..io.dem import Dem, Grid
from .config import (
    CLASS_ABOVE,
    CLASS_BELOW,
    CLASS_NAMES,
    CLASS_NO_DATA,
    CLASS_UNCERTAIN,
    CLASS_WITHIN,
    ReportConfig,
)

log = logging.getLogger(__name__)

#: 1.4826 * MAD estimates the standard deviation of normally distributed data (Hoehle & Hoehle 2009).
NMAD_FACTOR = 1.4826
#: P90 of |N(0, s)| is 1.6449 s: LE90 of a zero-mean normal error (ASPRS / NSSDA convention).
LE90_FACTOR = 1.6449


@dataclass(frozen=True)
class Deviation:
    """As-built minus design on the survey DEM's cells; NaN where either is missing."""

    grid: Grid
    asbuilt_m: np.ndarray
    """(ny, nx) survey elevation (NaN = no data)."""
    design_m: np.ndarray
    """(ny, nx) design elevation at cell centres (NaN = outside the design)."""
    deviation_m: np.ndarray
    """(ny, nx) as-built minus design (NaN = outside the design or not surveyed)."""
    sigma_m: np.ndarray | None
    """(ny, nx) survey sigma, or None when the DEM has no ``sigma`` band."""
    cls: np.ndarray
    """(ny, nx) int8 class code (config.CLASS_*), -1 outside the design."""

    @property
    def in_design(self) -> np.ndarray:
        return np.isfinite(self.design_m)

    @property
    def covered(self) -> np.ndarray:
        return np.isfinite(self.deviation_m)

    @property
    def cell_area_m2(self) -> float:
        return self.grid.cell_m**2


def compute_deviation(dem: Dem, design: Surface, cfg: ReportConfig) -> Deviation:
    """Sample the design on the DEM's cell centres and classify every cell.

    Raises
    ------
    InputDataError
        The design does not overlap the DEM, or overlaps only cells without survey data.
    """
    grid = dem.grid
    z = dem.band("elevation")
    d = design.sample_grid(grid)
    in_design = np.isfinite(d)
    g_ext = (grid.x0_m, grid.x0_m + grid.nx * grid.cell_m, grid.y0_m, grid.y0_m + grid.ny * grid.cell_m)
    if not in_design.any():
        e = design.extent
        raise InputDataError(
            f"design '{design.name}' ({design.path}) does not overlap the survey DEM: design x {e[0]:.2f}..{e[1]:.2f}, "
            f"y {e[2]:.2f}..{e[3]:.2f} m; DEM x {g_ext[0]:.2f}..{g_ext[1]:.2f}, y {g_ext[2]:.2f}..{g_ext[3]:.2f} m "
            "(are both in the same frame and CRS?)"
        )
    dev = z - d
    covered = np.isfinite(dev)
    if not covered.any():
        raise InputDataError(
            f"design '{design.name}' ({design.path}) overlaps the DEM grid only where the survey has no data; nothing to compare"
        )
    sigma = dem.bands.get("sigma")
    lo, hi = cfg.tolerance_m
    cls = np.full(grid.shape, -1, np.int8)
    cls[in_design] = CLASS_NO_DATA
    if sigma is not None:
        # A cell with an unknown sigma is classed on its deviation alone (k = 0), like a DEM without sigma.
        k = cfg.confidence_z * np.where(np.isfinite(sigma), sigma, 0.0)
    else:
        k = np.zeros(grid.shape)
    with np.errstate(invalid="ignore"):
        within = covered & (dev - k >= lo) & (dev + k <= hi)
        above = covered & (dev - k > hi)
        below = covered & (dev + k < lo)
    cls[covered] = CLASS_UNCERTAIN
    cls[within] = CLASS_WITHIN
    cls[above] = CLASS_ABOVE
    cls[below] = CLASS_BELOW
    return Deviation(grid, z, d, dev, sigma, cls)


def _loc(xc: np.ndarray, yc: np.ndarray, flat_index: int) -> dict:
    """Centre of the cell ``flat_index`` given the grid's ``centers()``."""
    return {"x_m": float(xc.flat[flat_index]), "y_m": float(yc.flat[flat_index])}


def statistics(
    dv: Deviation, cfg: ReportConfig, design_area_2d_m2: float | None, blockers: tuple[str, ...] = ()
) -> dict:
    """Deviation statistics, class areas and percentages, volumes and the verdict (summary.json keys).

    Every percentage is of the whole design: its plan area, the part outside the survey grid included
    (that part is "not surveyed"). An unbounded plane has no area of its own: its part on the grid is the
    whole design. ``blockers`` are problems found before the comparison (a unit mismatch) that make any
    verdict but ``inconclusive`` untrustworthy; see ``verdict``.
    """
    a = dv.cell_area_m2
    cov = dv.covered
    d = dv.deviation_m[cov]
    n = int(d.size)
    med = float(np.median(d))
    flat = np.where(cov.ravel(), dv.deviation_m.ravel(), np.nan)
    counts = {c: int((dv.cls == c).sum()) for c in CLASS_NAMES}
    n_design = int(dv.in_design.sum())
    lo, hi = cfg.tolerance_m
    xc, yc = dv.grid.centers()

    stats = {
        "count": n,
        "mean_m": float(d.mean()),
        "bias_m": float(d.mean()),
        "median_m": med,
        "std_m": float(d.std(ddof=1)) if n > 1 else 0.0,
        "rmse_m": float(np.sqrt(np.mean(d**2))),
        "nmad_m": float(NMAD_FACTOR * np.median(np.abs(d - med))),
        "min_m": float(d.min()),
        "min_at": _loc(xc, yc, int(np.nanargmin(flat))),
        "max_m": float(d.max()),
        "max_at": _loc(xc, yc, int(np.nanargmax(flat))),
        "p05_m": float(np.percentile(d, 5)),
        "p95_m": float(np.percentile(d, 95)),
    }
    if dv.sigma_m is not None:
        s = dv.sigma_m[cov]
        s = s[np.isfinite(s)]
        stats["sigma_median_m"] = float(np.median(s)) if s.size else None
        stats["sigma_p95_m"] = float(np.percentile(s, 95)) if s.size else None
    on_grid = n_design * a
    # Cell centres sample the outline: a design wholly on the grid differs from its TIN area by the boundary
    # cells (about 1 %), which is not "off the grid".
    off_grid = (
        design_area_2d_m2 - on_grid
        if design_area_2d_m2 is not None and design_area_2d_m2 > on_grid * 1.02
        else 0.0
    )
    total = on_grid + off_grid
    areas = {
        "cell_m": dv.grid.cell_m,
        "design_cells": n_design,
        "design_area_m2": total,
        "design_area_on_grid_m2": on_grid,
        "design_area_off_grid_m2": off_grid,
        "design_area_2d_m2": design_area_2d_m2,
        "covered_area_m2": n * a,
        "within_area_m2": counts[CLASS_WITHIN] * a,
        "above_area_m2": counts[CLASS_ABOVE] * a,
        "below_area_m2": counts[CLASS_BELOW] * a,
        "uncertain_area_m2": counts[CLASS_UNCERTAIN] * a,
        "uncovered_area_m2": counts[CLASS_NO_DATA] * a + off_grid,
    }
    for k in ("within", "above", "below", "uncertain", "uncovered", "covered"):
        areas[f"percent_{k}"] = 100.0 * areas[f"{k}_area_m2"] / total if total else float("nan")
    # shares of the whole design (they add up to 100 with percent_within and percent_uncovered)
    areas["out_area_m2"] = areas["above_area_m2"] + areas["below_area_m2"]
    areas["percent_out"] = areas["percent_above"] + areas["percent_below"]
    sig = dv.sigma_m[cov] if dv.sigma_m is not None else None
    sig = np.where(np.isfinite(sig), sig, 0.0) if sig is not None else None
    volumes = {
        "cut_m3": float(np.clip(d, 0, None).sum() * a),
        "fill_m3": float(np.clip(-d, 0, None).sum() * a),
        "net_m3": float(d.sum() * a),
        "cut_beyond_tolerance_m3": float(np.clip(d - hi, 0, None).sum() * a),
        "fill_beyond_tolerance_m3": float(np.clip(lo - d, 0, None).sum() * a),
        # survey uncertainty of net: cells independent (lower bound) / fully correlated (upper bound)
        "net_sigma_independent_m3": float(np.sqrt((sig**2).sum()) * a) if sig is not None else None,
        "net_sigma_correlated_m3": float(sig.sum() * a) if sig is not None else None,
    }
    v, reasons = verdict(areas, cfg, blockers)
    return {
        "statistics": stats,
        "areas": areas,
        "volumes": volumes,
        "verdict": v,
        "pass": v == "pass",
        "verdict_reasons": reasons,
    }


def verdict(areas: dict, cfg: ReportConfig, blockers: tuple[str, ...] = ()) -> tuple[str, list[str]]:
    """``pass``, ``fail`` or ``inconclusive`` and the reasons, all in shares of the whole design.

    - ``inconclusive`` when a blocker was found (the comparison itself is in doubt, so neither a pass nor a
      fail can be trusted), else
    - ``fail`` when more than ``max_out_pct`` of the design is out of tolerance (significantly above or below:
      known, whatever the rest holds), else
    - ``inconclusive`` when less than ``min_coverage_pct`` of the design was surveyed, or when out plus
      uncertain exceed ``max_out_pct`` (the survey cannot confirm a pass), else
    - ``pass``.
    """
    out, unc, cov = areas["percent_out"], areas["percent_uncertain"], areas["percent_covered"]
    total = areas["design_area_m2"]
    reasons = list(blockers)
    if out > cfg.max_out_pct:
        reasons.append(
            f"{out:.1f} % of the design is out of tolerance ({areas['out_area_m2']:.2f} of {total:.2f} m²; "
            f"more than {cfg.max_out_pct:g} % fails)"
        )
    if cov < cfg.min_coverage_pct:
        off = areas["design_area_off_grid_m2"]
        where = f"; {off:.2f} m² of the design lie outside the survey grid" if off else ""
        reasons.append(
            f"only {cov:.1f} % of the design was surveyed ({areas['covered_area_m2']:.2f} of {total:.2f} m²{where}); "
            f"a verdict needs {cfg.min_coverage_pct:g} %"
        )
    if out <= cfg.max_out_pct and out + unc > cfg.max_out_pct:
        reasons.append(
            f"{out:.1f} % of the design out of tolerance plus {unc:.1f} % uncertain is more than "
            f"{cfg.max_out_pct:g} %: the survey is not precise enough to confirm a pass"
        )
    if blockers:
        v = "inconclusive"
    elif out > cfg.max_out_pct:
        v = "fail"
    elif reasons:
        v = "inconclusive"
    else:
        v = "pass"
    return v, reasons


def hotspots(dv: Deviation, cfg: ReportConfig) -> tuple[list[dict], np.ndarray]:
    """Connected regions (8-neighbour) of cells classed above or below tolerance.

    Returns
    -------
    list of dict
        One per region of at least ``min_hotspot_area_m2``, largest |volume beyond design| first, with
        id, kind, cells, area, mean/max deviation, centroid, location of the extreme and bounding box.
    ndarray
        (ny, nx) int32 label image with the same ids (0 = none).
    """
    from scipy import ndimage

    g = dv.grid
    xc, yc = g.centers()
    a = dv.cell_area_m2
    structure = np.ones((3, 3), bool)
    rows: list[dict] = []
    out_labels = np.zeros(g.shape, np.int32)
    parts = []
    for kind, code in (("above", CLASS_ABOVE), ("below", CLASS_BELOW)):
        lab, n = ndimage.label(dv.cls == code, structure=structure)
        if n == 0:
            continue
        idx = np.arange(1, n + 1)
        dev = np.where(lab > 0, dv.deviation_m, 0.0)
        cells = ndimage.sum_labels(np.ones(g.shape), lab, idx)
        s = ndimage.sum_labels(dev, lab, idx)
        ext_pos = ndimage.maximum_position(dev if code == CLASS_ABOVE else -dev, lab, idx)
        cx = ndimage.sum_labels(xc, lab, idx) / cells
        cy = ndimage.sum_labels(yc, lab, idx) / cells
        objs = ndimage.find_objects(lab)
        # The centroid of a C-shaped region lies outside it: also give the region's cell nearest the centroid.
        ccx, ccy = np.r_[0.0, cx][lab], np.r_[0.0, cy][lab]
        inside = np.array(ndimage.minimum_position((xc - ccx) ** 2 + (yc - ccy) ** 2, lab, idx)).reshape(
            -1, 2
        )
        keep = cells * a >= cfg.min_hotspot_area_m2
        parts.append(
            (
                kind,
                lab,
                idx[keep],
                cells[keep],
                s[keep],
                np.array(ext_pos)[keep],
                cx[keep],
                cy[keep],
                [objs[i - 1] for i in idx[keep]],
                inside[keep],
            )
        )
    for kind, _lab, idx, cells, s, ext_pos, cx, cy, objs, inside in parts:
        for lid, nc, sm, (r, c), x, y, ob, (ri, ci) in zip(
            idx, cells, s, ext_pos, cx, cy, objs, inside, strict=True
        ):
            rows.append(
                {
                    "kind": kind,
                    "_label": int(lid),
                    "cells": int(nc),
                    "area_m2": float(nc * a),
                    "mean_deviation_m": float(sm / nc),
                    "max_deviation_m": float(dv.deviation_m[r, c]),
                    "volume_m3": float(sm * a),
                    "centroid_x_m": float(x),
                    "centroid_y_m": float(y),
                    "inside_x_m": float(xc[ri, ci]),
                    "inside_y_m": float(yc[ri, ci]),
                    "extreme_x_m": float(xc[r, c]),
                    "extreme_y_m": float(yc[r, c]),
                    "xmin_m": float(g.x0_m + ob[1].start * g.cell_m),
                    "xmax_m": float(g.x0_m + ob[1].stop * g.cell_m),
                    "ymin_m": float(g.y0_m + (g.ny - ob[0].stop) * g.cell_m),
                    "ymax_m": float(g.y0_m + (g.ny - ob[0].start) * g.cell_m),
                }
            )
    rows.sort(key=lambda h: -abs(h["volume_m3"]))
    for kind, lab, *_ in parts:
        # relabel the kept regions of this kind with their rank; dropped (small) regions map to 0
        lut = np.zeros(lab.max() + 1, np.int32)
        for new_id, h in enumerate(rows, start=1):
            if h["kind"] == kind:
                lut[h["_label"]] = new_id
        out_labels = np.where(lab > 0, lut[lab], out_labels)
    result = []
    for new_id, h in enumerate(rows, start=1):
        h.pop("_label")
        result.append({"id": new_id, **h})
    return result, out_labels


def clip_section(grid: Grid, section: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """The part of the line ``section`` (x1, y1, x2, y2) inside the grid's extent (Liang-Barsky clipping).

    Stations are laid every half cell along the line, so a line kilometres long must not be sampled beyond
    the grid. Raises ParameterError when the line misses the grid altogether.
    """
    x1, y1, x2, y2 = section
    dx, dy = x2 - x1, y2 - y1
    xmin, ymin = grid.x0_m, grid.y0_m
    xmax, ymax = xmin + grid.nx * grid.cell_m, ymin + grid.ny * grid.cell_m
    t0, t1 = 0.0, 1.0
    for p, q in ((-dx, x1 - xmin), (dx, xmax - x1), (-dy, y1 - ymin), (dy, ymax - y1)):
        if p == 0:
            if q < 0:
                t0, t1 = 1.0, 0.0
        elif p < 0:
            t0 = max(t0, q / p)
        else:
            t1 = min(t1, q / p)
    if t0 > t1:
        raise ParameterError(
            f"`section` {x1:g},{y1:g},{x2:g},{y2:g}: the line misses the survey DEM grid "
            f"(x {xmin:.2f}..{xmax:.2f}, y {ymin:.2f}..{ymax:.2f} m)"
        )
    return x1 + t0 * dx, y1 + t0 * dy, x1 + t1 * dx, y1 + t1 * dy


def cross_sections(dv: Deviation, design: Surface, cfg: ReportConfig) -> list[dict]:
    """Profiles along the design's main direction and across it (through the covered area's centroid), plus
    ``cfg.section`` when given (clipped to the grid, see ``clip_section``). Each carries the sampled stations and a second-order polynomial fit
    ``z = a2 s^2 + a1 s + a0`` of the as-built profile (s = metres from the section's start), the terrain
    features of the LSTM bucket-trajectory paper (section F)."""
    g = dv.grid
    xc, yc = g.centers()
    cov = dv.covered
    px, py = xc[cov], yc[cov]
    cx, cy = float(px.mean()), float(py.mean())
    az = np.radians(design.main_direction_deg())
    lines = []
    for name, ang in (("along", az), ("across", az + np.pi / 2)):
        u = np.array([np.cos(ang), np.sin(ang)])
        t = (px - cx) * u[0] + (py - cy) * u[1]
        t0, t1 = float(t.min()) - g.cell_m, float(t.max()) + g.cell_m
        lines.append((name, (cx + t0 * u[0], cy + t0 * u[1]), (cx + t1 * u[0], cy + t1 * u[1])))
    if cfg.section is not None:
        x1, y1, x2, y2 = clip_section(g, cfg.section)
        lines.append(("user", (x1, y1), (x2, y2)))
    lo, hi = cfg.tolerance_m
    out = []
    for name, (x1, y1), (x2, y2) in lines:
        length = float(np.hypot(x2 - x1, y2 - y1))
        s = np.arange(0.0, length + 1e-9, g.cell_m / 2) if length > 0 else np.zeros(1)
        f = s / length if length > 0 else s
        x = x1 + f * (x2 - x1)
        y = y1 + f * (y2 - y1)
        za = g.sample(dv.asbuilt_m, x, y)
        zd = design.sample(x, y)
        ok = np.isfinite(za)
        fit = None
        if ok.sum() >= 3:
            coef, res, *_ = np.polyfit(s[ok], za[ok], 2, full=True)
            rms = float(np.sqrt(np.mean((np.polyval(coef, s[ok]) - za[ok]) ** 2)))
            fit = {"a2": float(coef[0]), "a1": float(coef[1]), "a0": float(coef[2]), "rms_m": rms}
        dz = za - zd
        both = np.isfinite(dz)
        out.append(
            {
                "name": name,
                "start_m": [float(x1), float(y1)],
                "end_m": [float(x2), float(y2)],
                "length_m": length,
                "azimuth_deg": float(np.degrees(np.arctan2(y2 - y1, x2 - x1))),
                "samples": int(both.sum()),
                "mean_deviation_m": float(dz[both].mean()) if both.any() else None,
                "percent_within": float(100 * np.mean((dz[both] >= lo) & (dz[both] <= hi)))
                if both.any()
                else None,
                "fit": fit,
                "_s": s,
                "_asbuilt": za,
                "_design": zd,
            }
        )
    if cfg.section is not None and out[-1]["samples"] == 0:
        log.warning("`section` %s: the line crosses no surveyed design cell", cfg.section)
    return out


def checkpoint_accuracy(dem: Dem, x: np.ndarray, y: np.ndarray, z: np.ndarray, names: list[str]) -> dict:
    """Accuracy of the as-built DEM against independently surveyed points (DEM minus checkpoint)."""
    zs = dem.grid.sample(dem.elevation, x, y)
    ok = np.isfinite(zs)
    dz = zs - z
    d = dz[ok]
    res = {
        "points": int(len(z)),
        "used": int(ok.sum()),
        "outside_or_no_data": int((~ok).sum()),
        "residuals": [
            {
                "name": n,
                "x_m": float(a),
                "y_m": float(b),
                "z_m": float(c),
                "dz_m": float(e) if np.isfinite(e) else None,
            }
            for n, a, b, c, e in zip(names, x, y, z, dz, strict=True)
        ],
    }
    if d.size == 0:
        log.warning(
            "no checkpoint falls on a surveyed DEM cell; no accuracy statement%s",
            swapped_hint(dem, np.asarray(x, float), np.asarray(y, float), 0),
        )
        return {**res, "rmse_m": None, "mean_m": None, "std_m": None, "le90_m": None, "le90_normal_m": None}
    rmse = float(np.sqrt(np.mean(d**2)))
    return {
        **res,
        "rmse_m": rmse,
        "mean_m": float(d.mean()),
        "std_m": float(d.std(ddof=1)) if d.size > 1 else 0.0,
        "max_abs_m": float(np.abs(d).max()),
        # LE90: 90th percentile of |dz| among the points; and 1.6449 x RMSE, its value for a zero-mean normal error
        "le90_m": float(np.percentile(np.abs(d), 90)),
        "le90_normal_m": LE90_FACTOR * rmse,
    }


def pseudo_image(dem: Dem) -> tuple[np.ndarray, np.ndarray, dict]:
    """The survey terrain as the normalised grid pseudo-image of EGTN (2024) section 3.2.1, eqs. 8-14.

    G(i_y, i_x) holds the elevation of cell (eq. 10: i_x from x_min, i_y from y_min, so row 0 is the
    *smallest* y, unlike the GeoTIFF) measured from z_min, and 0 where there is no data (eq. 11, with z
    taken relative to z_min so that "0 otherwise" is the bottom of the range rather than an arbitrary
    datum); eq. 13 normalises it to [0, 1]. Eq. 14 as printed divides an image already in [0, 1] by 255;
    we read it as the 8-bit quantisation of the PNG (value * 255), and keep the float image in the .npy.

    Returns
    -------
    image : (H, W) float32 in [0, 1]
    valid : (H, W) bool, cells that held survey data
    meta : dict, what a consumer needs to map pixels back to metres
    """
    g = dem.grid
    z = np.flipud(dem.elevation)
    valid = np.isfinite(z)
    if not valid.any():
        raise InputDataError("the survey DEM has no valid cell; no terrain grid to export")
    z_min, z_max = float(np.nanmin(z)), float(np.nanmax(z))
    G = np.where(valid, z - z_min, 0.0)
    span = float(G.max() - G.min())
    image = ((G - G.min()) / span if span > 0 else np.zeros_like(G)).astype(np.float32)
    meta = {
        "equations": "EGTN 2024 sec. 3.2.1 eqs. 8-14",
        "grid_width": g.nx,
        "grid_height": g.ny,
        "x_min_m": g.x0_m,
        "y_min_m": g.y0_m,
        "dx_m": g.cell_m,
        "dy_m": g.cell_m,
        "z_min_m": z_min,
        "z_max_m": z_max,
        "row0": "smallest y (eq. 10)",
        "no_data_value": 0.0,
        "png_scale": 255,
        "crs": dem.crs,
    }
    return image, valid, meta
