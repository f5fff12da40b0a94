"""The report stage: as-built DEM against a design surface -> REPORT_DIR with HTML, rasters, tables."""

from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import io
import json
import logging
import os
import platform
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from .. import __version__
from ..design import Surface, load_design
from ..errors import InputDataError
from ..georef import MetricView, metric_view
from ..io.atomic import atomic_dir
from ..io.dem import Dem, read_dem, write_dem
from ..jsonutil import to_jsonable
from . import analysis, checks, figures, stations
from .config import ReportConfig, ReportResult
from .html import render_html

log = logging.getLogger(__name__)

SCHEMA = "inspect-report/1"
DEM_NAMES = ("dem.tif", "dem.npz")


def load_asbuilt(path: str | os.PathLike) -> tuple[Dem, Path]:
    """The as-built DEM: OUT/dem.tif (or dem.npz) of a survey output folder, or a DEM file given directly.

    In the file's own units; ``run`` computes on its ``georef.metric_view``."""
    p = Path(path)
    if p.is_dir():
        for name in DEM_NAMES:
            if (p / name).is_file():
                p = p / name
                break
        else:
            raise InputDataError(
                f"{p}: no dem.tif or dem.npz in this folder (pass a survey output folder or a DEM .tif/.npz)"
            )
    elif not p.exists():
        raise InputDataError(f"as-built not found: {p} (pass a survey output folder or a DEM .tif/.npz)")
    elif p.suffix.lower() not in (".tif", ".tiff", ".npz"):
        raise InputDataError(f"{p}: the as-built must be a DEM .tif/.npz or a survey output folder")
    dem = read_dem(p)
    if "elevation" not in dem.bands:
        raise InputDataError(f"{p}: the DEM has no 'elevation' band (has: {', '.join(dem.bands)})")
    return dem, p


#: Hotspot keys that are positions (converted back to the CRS's units in the files a report writes).
HOTSPOT_POSITIONS = ("centroid_x_m", "centroid_y_m", "inside_x_m", "inside_y_m", "extreme_x_m", "extreme_y_m",
                     "xmin_m", "xmax_m", "ymin_m", "ymax_m")  # fmt: skip


def _positions_in_crs(view: MetricView, hs: list[dict], sections: list[dict], check: dict | None):
    """Hotspots, sections and checkpoint residuals with their positions in the DEM's CRS units.

    The report computes in metres (``georef.metric_view``); positions go back to the units the DEM and the
    design are in, so that a GIS overlays hotspots.geojson / hotspots.csv where they belong. Lengths, areas,
    volumes and deviations stay metres.
    """
    if not view.is_scaled:
        return hs, sections, check
    kh, kv = view.metres_per_unit, view.metres_per_vertical_unit
    hs = [{k: (v / kh if k in HOTSPOT_POSITIONS else v) for k, v in h.items()} for h in hs]
    sections = [
        {**s, "start_m": [v / kh for v in s["start_m"]], "end_m": [v / kh for v in s["end_m"]]}
        for s in sections
    ]
    if check is not None:
        res = [
            {**r, "x_m": r["x_m"] / kh, "y_m": r["y_m"] / kh, "z_m": r["z_m"] / kv}
            for r in check["residuals"]
        ]
        check = {**check, "residuals": res}
    return hs, sections, check


def _measured_only(dem: Dem, cfg: ReportConfig) -> tuple[Dem, int]:
    """Blank the cells a DEM marks as interpolated (``filled`` > 0 or ``count`` == 0): a report never fills gaps."""
    if cfg.use_filled:
        return dem, 0
    z = dem.elevation
    interp = np.zeros(z.shape, bool)
    if "filled" in dem.bands:
        interp |= np.nan_to_num(dem.bands["filled"]) > 0.5
    if "count" in dem.bands:
        interp |= np.nan_to_num(dem.bands["count"], nan=1.0) <= 0
    interp &= np.isfinite(z)
    n = int(interp.sum())
    if n == 0:
        return dem, 0
    bands = dict(dem.bands)
    for k in ("elevation", "sigma"):
        if k in bands:
            bands[k] = np.where(interp, np.nan, bands[k])
    return Dem(dem.grid, bands, dem.crs, dem.tags), n


CONTROL_KEYS = ("file", "applied", "reason", "fitted", "held", "points_used", "outliers", "off_area",
                "rms_before_cm", "rms_after_cm")  # fmt: skip
CONTROL_POINT_KEYS = ("name", "x", "y", "z", "status", "before_cm", "after_cm", "loo_cm")


def control_record(block) -> dict | None:
    """survey.json's ``control`` block as a report shows it: the fit's outcome (``CONTROL_KEYS``) and each
    point (``CONTROL_POINT_KEYS``; x, y, z in the DEM's units). None without control points, or for a block
    this version cannot read (its points are then not shown rather than shown wrong)."""
    if not isinstance(block, dict) or not isinstance(block.get("points"), list):
        return None
    points = [
        {k: p.get(k) for k in CONTROL_POINT_KEYS}
        for p in block["points"]
        if isinstance(p, dict) and all(isinstance(p.get(k), (int, float)) for k in "xyz")
    ]
    if len(points) != len(block["points"]):
        log.warning("survey.json: its control points are not all readable; they are not shown")
        return None
    rec = {k: block.get(k) for k in CONTROL_KEYS}
    for k in ("fitted", "held", "outliers", "off_area"):  # lists the page joins: absent or null is none
        v = rec[k]
        rec[k] = [str(x) for x in v] if isinstance(v, list) else []
    rec["applied"] = rec["applied"] is True
    return {**rec, "points": points}


def survey_record(dem_path: Path) -> dict:
    """What the survey.json beside ``dem_path`` records about how the survey was made.

    Keys ``site``, ``surveyed_at`` (ISO time), ``rig`` and ``prior`` (each ``{path, sha256}``) from its
    ``inputs``, ``placement_sigma_cm`` and ``placement_budget`` (the placement chain's error budget),
    ``placement_note`` (what limits the placement for lack of sensors), ``prior_kind`` (``guess`` when the
    survey's prior was no measurement, e.g. the design), ``mount_warnings`` (the survey's mount check: the
    rig it ran with against its own data, docs/mount_check.md; ``[]`` when it had none), ``mount_refined``
    (the camera's x, y in cm the sweep moved the rig by, docs/mount_check.md ``--refine-mount``),
    ``control`` (the control points the survey was adjusted to, :func:`control_record`),
    and ``survey_json`` (its path); None for anything not recorded (a DEM given without its
    survey folder, or a survey.json written before these were recorded).
    """
    rec: dict = {
        "survey_json": None,
        "site": None,
        "surveyed_at": None,
        "rig": None,
        "prior": None,
        "placement_sigma_cm": None,
        "placement_budget": None,
        "placement_note": None,
        "prior_kind": None,
        "mount_warnings": None,
        "mount_refined": None,
        "control": None,
    }
    f = dem_path.parent / "survey.json"
    if dem_path.name not in DEM_NAMES or not f.is_file():
        return rec
    try:
        data = json.loads(f.read_text())
    except (OSError, ValueError) as err:
        log.warning("%s: not readable JSON (%s); the survey's inputs are not shown", f, err)
        return rec
    rec["survey_json"] = str(f)
    if isinstance(data, dict) and isinstance(data.get("placement_note"), str):
        rec["placement_note"] = data["placement_note"]
    if isinstance(data, dict) and isinstance(data.get("prior"), dict):
        rec["prior_kind"] = data["prior"].get("kind")
    mc = data.get("mount_check") if isinstance(data, dict) else None
    if isinstance(mc, dict) and isinstance(mc.get("warnings"), list):
        rec["mount_warnings"] = [w for w in mc["warnings"] if isinstance(w, str)]
    applied = ((data.get("mount_refine") or {}) if isinstance(data, dict) else {}).get("applied")
    if isinstance(applied, dict) and all(isinstance(applied.get(k), (int, float)) for k in ("x_m", "y_m")):
        rec["mount_refined"] = (100.0 * applied["x_m"], 100.0 * applied["y_m"])
    if isinstance(data, dict):
        rec["control"] = control_record(data.get("control"))
    if isinstance(data, dict) and isinstance(data.get("placement_budget"), dict):
        rec["placement_sigma_cm"] = data.get("placement_sigma_cm")
        rec["placement_budget"] = data["placement_budget"]
    inputs = data.get("inputs") if isinstance(data, dict) else None
    if not isinstance(inputs, dict):
        return rec
    for k in ("site", "surveyed_at"):
        if isinstance(inputs.get(k), str) and inputs[k]:
            rec[k] = inputs[k]
    for k in ("rig", "prior"):
        v = inputs.get(k)
        if isinstance(v, dict) and isinstance(v.get("path"), str):
            rec[k] = {
                "path": v["path"],
                "sha256": v.get("sha256") if isinstance(v.get("sha256"), str) else None,
            }
    return rec


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def key_figures(summary: dict) -> dict:
    """The flat subset of summary.json that ``inspect report --json`` prints (docs/report.md)."""
    st, a, v = summary["statistics"], summary["areas"], summary["volumes"]
    out = {
        "report_dir": summary["report_dir"],
        "verdict": summary["verdict"],
        "pass": summary["pass"],
        "count": st["count"],
        "bias_m": st["bias_m"],
        "mean_m": st["mean_m"],
        "median_m": st["median_m"],
        "std_m": st["std_m"],
        "rmse_m": st["rmse_m"],
        "nmad_m": st["nmad_m"],
        "percent_within": a["percent_within"],
        "percent_above": a["percent_above"],
        "percent_below": a["percent_below"],
        "percent_uncertain": a["percent_uncertain"],
        "percent_uncovered": a["percent_uncovered"],
        "percent_covered": a["percent_covered"],
        "percent_out": a["percent_out"],
        "design_area_m2": a["design_area_m2"],
        "cut_m3": v["cut_m3"],
        "fill_m3": v["fill_m3"],
        "net_m3": v["net_m3"],
        "hotspots": summary["hotspots"]["count"],
    }
    c = summary.get("checkpoints")
    if c:
        out["checkpoint_rmse_m"] = c["rmse_m"]
        out["checkpoint_le90_m"] = c["le90_m"]
    return out


def _hotspots_geojson(labels: np.ndarray, hs: list[dict], dem: Dem) -> dict:
    """Hotspot outlines (cell edges) as GeoJSON polygons in the DEM's coordinates."""
    from rasterio.features import shapes
    from rasterio.transform import from_origin

    g = dem.grid
    tr = from_origin(g.x0_m, g.y0_m + g.ny * g.cell_m, g.cell_m, g.cell_m)
    polys: dict[int, list] = {}
    for geom, val in shapes(labels.astype(np.int32), mask=labels > 0, transform=tr, connectivity=8):
        polys.setdefault(int(val), []).append(geom["coordinates"])
    feats = []
    for h in hs:
        p = polys.get(h["id"], [])
        geom = (
            {"type": "Polygon", "coordinates": p[0]}
            if len(p) == 1
            else {"type": "MultiPolygon", "coordinates": p}
        )
        feats.append({"type": "Feature", "id": h["id"], "geometry": geom, "properties": h})
    fc = {"type": "FeatureCollection", "features": feats}
    # RFC 7946 assumes WGS84; these are projected / vehicle-frame metres, so say which (GeoJSON 2008 "crs" member).
    fc["crs"] = {
        "type": "name",
        "properties": {"name": dem.crs or "vehicle frame (x forward, y left, metres)"},
    }
    return fc


def _write_hotspots_csv(path: Path, hs: list[dict]) -> None:
    cols = ["id", "kind", "cells", "area_m2", "mean_deviation_m", "max_deviation_m", "volume_m3", "centroid_x_m",
            "centroid_y_m", "inside_x_m", "inside_y_m", "extreme_x_m", "extreme_y_m", "xmin_m", "xmax_m", "ymin_m", "ymax_m"]  # fmt: skip
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        w.writerows([[f"{h[c]:.6f}" if isinstance(h[c], float) else h[c] for c in cols] for h in hs])


def _read_checkpoints(
    path: Path, columns: str | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    from ..io.points import read_points

    t = read_points(path, columns, "`checkpoints`")
    x, y, z = t.xyz.T
    return x, y, z, list(t.row_names)


def run(
    asbuilt: str | os.PathLike,
    design: str | os.PathLike | Surface,
    out_dir: str | os.PathLike,
    cfg: ReportConfig = ReportConfig(),
    surface: str | None = None,
    checkpoints: str | os.PathLike | None = None,
    force: bool = False,
    command: str | None = None,
    checkpoint_columns: str | None = None,
) -> ReportResult:
    """Compare an as-built DEM with a design and write the report folder.

    Parameters
    ----------
    asbuilt
        Survey output folder (holding dem.tif with bands elevation, sigma, count) or a DEM .tif/.npz.
    design
        A design file or ``plane:`` spec (see inspect_cli.design), or an already loaded ``Surface``.
    out_dir
        Report folder; written under a temporary name and renamed at the end.
    cfg
        Tolerances and options.
    surface
        Surface name when the design file holds several.
    checkpoints
        A point file of independently surveyed points (``io.points.read_points``: a header naming x, y, z
        or easting, northing, elevation, and optionally name).
    checkpoint_columns
        The column order of a ``checkpoints`` file without a header, e.g. ``PNEZD``.
    force
        Replace ``out_dir`` if it exists.
    command
        The command line, recorded in the provenance.
    """
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    warnings: list[str] = []

    def warn(msg: str) -> None:
        log.warning(msg)
        warnings.append(msg)

    lo, hi = cfg.tolerance_m
    if not (lo <= 0 <= hi) or lo == hi:
        from ..errors import ParameterError

        raise ParameterError(
            f"tolerance_m ({lo:+g}, {hi:+g}): needs lower <= 0 <= upper and lower < upper (metres)"
        )
    tol_warning = checks.tolerance_warning(cfg.tolerance_m)
    if tol_warning:
        warn(tol_warning)
    out_path = Path(out_dir)
    # cheap checks first: a clash with an existing folder must not cost the whole analysis
    if out_path.exists() and not out_path.is_dir():
        raise InputDataError(f"output {out_path} exists and is not a folder")
    if out_path.exists() and not force:
        from ..errors import ParameterError

        raise ParameterError(f"output folder exists: {out_path} (pass `force=True` to replace it)")
    if checkpoints is not None and not Path(checkpoints).is_file():
        raise InputDataError(f"`checkpoints` {checkpoints}: file not found")
    t = time.perf_counter()
    cfg_given = cfg  # the parameters as the user gave them, in the DEM's units, for summary.json
    dem_file, dem_path = load_asbuilt(asbuilt)
    view = metric_view(dem_file, f"{dem_path}: CRS")
    dem = view.dem
    kh, kv = view.metres_per_unit, view.metres_per_vertical_unit
    if view.is_scaled:
        # Positions the user gives (section ends, checkpoints, a plane's point) are in the DEM's units.
        if cfg.section is not None:
            cfg = replace(cfg, section=tuple(v * kh for v in cfg.section))  # recorded as given (cfg_given)
        warn(
            f"{dem_path.name} is in {view.crs.text} ({view.crs.units_note}): deviations, tolerances, areas and "
            "volumes are reported in metres; positions (hotspots, sections, checkpoints) in the CRS's units"
        )
    if cfg.section is not None:
        analysis.clip_section(dem.grid, cfg.section)  # a line missing the grid fails now, not after the work
    surf = design if isinstance(design, Surface) else load_design(design, surface)
    if view.is_scaled and surf.is_plane:
        x0, y0, z0, gx, gy = surf.plane
        surf = replace(surf, plane=(x0 * kh, y0 * kh, z0 * kv, gx * kv / kh, gy * kv / kh))
    cp_table = _read_checkpoints(Path(checkpoints), checkpoint_columns) if checkpoints is not None else None
    # Before the metric view: control points and checkpoints are both in the DEM's own units.
    if cp_table is not None:
        reused, sj = checks.control_reuse(dem_path, cp_table[3], cp_table[0], cp_table[1])
        if reused:
            raise InputDataError(
                f"`checkpoints` {checkpoints}: {len(reused)} of its points are control points the survey was "
                f"adjusted to ({sj}): {', '.join(reused)}; they cannot check it: give checkpoints not used as control"
            )
    if cp_table is not None and view.is_scaled:
        cp_table = (cp_table[0] * kh, cp_table[1] * kh, cp_table[2] * kv, cp_table[3])
    warnings.extend(surf.notes)
    timings["read inputs"] = time.perf_counter() - t

    from ..georef import same_crs

    if dem.crs and surf.crs and not same_crs(dem.crs, surf.crs):
        raise InputDataError(
            f"{dem_path} is in {dem.crs} but the design {surf.source} is in {surf.crs}: reproject one of them "
            "(the survey writes the site CRS of site.yaml)"
        )
    if dem.crs and not surf.crs:
        warn(
            f"the DEM is in {dem.crs} but the design states no CRS; assuming the design is in the same coordinates"
        )
    elif surf.crs and not dem.crs:
        warn(
            f"the design is in {surf.crs} but the DEM is in the vehicle frame (no CRS); give the site its crs and "
            "T_site_vehicle (or GNSS) in site.yaml so that the survey is written in the design's coordinates"
        )
    dem, n_interp = _measured_only(dem, cfg)
    if n_interp:
        warn(
            f"{dem_path.name}: {n_interp} interpolated cells (band 'filled' or count 0) treated as not surveyed"
        )
    if "sigma" not in dem.bands:
        warn(
            f"{dem_path.name} has no 'sigma' band: survey uncertainty unknown, significance classes skipped (no cell is 'uncertain')"
        )

    t = time.perf_counter()
    units = checks.unit_mismatch(dem, surf)
    try:
        dv = analysis.compute_deviation(dem, surf, cfg)
    except InputDataError as err:
        if units is None:
            raise
        raise InputDataError(
            f"design '{surf.name}' ({surf.path}) cannot be compared with the survey as read: {units.message}"
        ) from err
    # A unit mismatch is the verdict's first reason (it makes any pass or fail meaningless), not a warning too.
    res = analysis.statistics(dv, cfg, surf.area_2d_m2, blockers=(units.message,) if units else ())
    datum = checks.datum_warning(res["statistics"]["median_m"])
    if datum and units is None:
        warn(datum)
    survey = survey_record(dem_path)
    placement = checks.placement_warning(survey, cfg.tolerance_m)
    if placement:
        warn(placement)
    if survey["placement_note"]:
        warn(survey["placement_note"])
    for w in survey["mount_warnings"] or ():
        # The survey's own data put the camera off the rig it ran with: the DEM may sit wrong, and says nothing.
        warn(f"survey: {w}")
    timings["deviation and statistics"] = time.perf_counter() - t

    t = time.perf_counter()
    hs, labels = analysis.hotspots(dv, cfg)
    sections = analysis.cross_sections(dv, surf, cfg)
    timings["hotspots and sections"] = time.perf_counter() - t

    check = None
    if cp_table is not None:
        x, y, z, names = cp_table
        check = {"file": str(checkpoints), **analysis.checkpoint_accuracy(dem, x, y, z, names)}

    inputs = [{"role": "as-built DEM", "path": str(dem_path), "sha256": _sha256(dem_path)}]
    if not surf.is_plane and Path(surf.path).is_file():
        inputs.append({"role": "design", "path": surf.path, "sha256": _sha256(Path(surf.path))})
    else:
        inputs.append({"role": "design", "path": surf.path, "sha256": "(parametric)"})
    if checkpoints is not None:
        inputs.append({"role": "checkpoints", "path": str(checkpoints), "sha256": _sha256(Path(checkpoints))})
    hs_out, sections_out, check = _positions_in_crs(
        view, hs, [{k: v for k, v in s.items() if not k.startswith("_")} for s in sections], check
    )
    merge_doc = stations.read_merge(dem_path)
    # In the DEM's own units (as each station's dem.tif is) for summary.json; the maps draw the metric view.
    outlines = stations.station_outlines(merge_doc, dem_file, dem_path.parent) if merge_doc else ()
    outlines_map = tuple(
        replace(o, segments=o.segments * kh, centre_xy=(o.centre_xy[0] * kh, o.centre_xy[1] * kh))
        for o in outlines
    )
    design_summary = {k: v for k, v in surf.summary().items() if k != "notes"}
    design_summary["path"] = surf.path
    g = dem.grid
    summary = {
        "schema": SCHEMA,
        "report_dir": str(Path(out_dir)),
        "verdict": res["verdict"],
        "pass": res["pass"],
        "verdict_reasons": res["verdict_reasons"],
        "statistics": res["statistics"],
        "areas": res["areas"],
        "volumes": res["volumes"],
        "significance": {"sigma_available": dv.sigma_m is not None, "confidence_z": cfg.confidence_z},
        "checks": {"unit_mismatch": units.to_dict() if units else None},
        "survey": survey,
        "stations": (
            stations.stations_summary(merge_doc, dem_path.parent / stations.MERGE_JSON, outlines)
            if merge_doc
            else None
        ),
        "hotspots": {"count": len(hs), "list": hs_out},
        "sections": sections_out,
        "checkpoints": check,
        "design": design_summary,
        "asbuilt": {
            "path": str(dem_path),
            **dem_file.grid.to_dict(),
            "bands": list(dem.bands),
            "crs": dem.crs,
            "units": view.crs.units_note if view.crs else "x, y, z in metres (vehicle frame)",
        },  # fmt: skip
        "parameters": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg_given).items()},
        "warnings": warnings,
        "provenance": {
            "tool_version": __version__,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "command": command or " ".join(sys.argv),
            "inputs": inputs,
            "timings_s": timings,
        },
    }

    t = time.perf_counter()
    gf = dem_file.grid  # the origin is a round number in the DEM's own units (feet stay feet)
    big = max(abs(gf.x0_m), abs(gf.y0_m)) > 1e4
    origin = (
        (float(np.floor(gf.x0_m / 100) * 100), float(np.floor(gf.y0_m / 100) * 100)) if big else (0.0, 0.0)
    )
    unit = view.unit_label()
    frame = figures.map_frame(
        dv, surf, dem.crs or surf.crs, (origin[0] * kh, origin[1] * kh),
        origin_text=tuple(f"{o:.0f}" + ("" if unit == "m" else f" {unit}") for o in origin), stations=outlines_map,
    )  # fmt: skip
    ctrl = survey["control"]
    # The map is in metres (the metric view); survey.json's control points are in the DEM's units.
    ctrl_map = [{**p, "x_m": p["x"] * kh, "y_m": p["y"] * kh} for p in ctrl["points"]] if ctrl else []
    heat = figures.heatmap(dv, cfg.tolerance_m, frame, sections, hs, control=ctrl_map)
    images = {
        "heatmap": heat,
        "classes": figures.class_map(dv, frame, hs),
        "histogram": figures.histogram(dv, cfg.tolerance_m),
        "sigma": figures.sigma_map(dv, frame) if dv.sigma_m is not None else None,
        "sections": [figures.section_plot(s, cfg.tolerance_m) for s in sections],
    }
    timings["figures"] = time.perf_counter() - t

    with atomic_dir(out_dir, force=force) as tmp:
        t = time.perf_counter()
        cls = np.where(dv.cls >= 0, dv.cls, np.nan).astype(np.float64)
        sigma = dv.sigma_m if dv.sigma_m is not None else np.full(g.shape, np.nan)
        tags = {"classes": "0 not surveyed, 1 within, 2 above (cut remaining), 3 below (over-dug), 4 uncertain",
                "tolerance_m": f"{lo},{hi}", "units": "deviation and sigma in metres"}  # fmt: skip
        if view.crs is not None:
            tags["units"] += f"; grid in {view.crs.text} ({view.crs.units_note})"
        # The grid in the DEM's own units (feet stay feet), so that the raster overlays the as-built.
        write_dem(
            tmp / "deviation.tif",
            Dem(dem_file.grid, {"deviation": dv.deviation_m, "sigma": np.where(dv.in_design, sigma, np.nan),
                                "class": cls}, crs=dem.crs, tags=tags),
        )  # fmt: skip
        (tmp / "deviation.png").write_bytes(heat)
        _write_hotspots_csv(tmp / "hotspots.csv", hs_out)
        (tmp / "hotspots.geojson").write_text(json.dumps(_hotspots_geojson(labels, hs_out, dem_file)))
        outputs = [
            "report.html",
            "deviation.png",
            "deviation.tif",
            "summary.json",
            "hotspots.csv",
            "hotspots.geojson",
        ]
        if cfg.export_grid:
            from PIL import Image

            image, valid, meta = analysis.pseudo_image(dem)
            np.save(tmp / "terrain_grid.npy", image)
            np.save(tmp / "terrain_grid_valid.npy", valid)
            Image.fromarray(np.round(image * 255).astype(np.uint8), mode="L").save(tmp / "terrain_grid.png")
            (tmp / "terrain_grid.json").write_text(json.dumps(meta, indent=2))
            outputs += ["terrain_grid.png", "terrain_grid.npy", "terrain_grid_valid.npy", "terrain_grid.json"]
        summary["outputs"] = outputs
        timings["write files"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t_all
        (tmp / "report.html").write_text(render_html(summary, images, origin, unit), encoding="utf-8")
        buf = io.StringIO()
        json.dump(to_jsonable(summary), buf, indent=2, allow_nan=False)
        (tmp / "summary.json").write_text(buf.getvalue())
    return ReportResult(Path(out_dir), summary, bool(res["pass"]), res["verdict"])
