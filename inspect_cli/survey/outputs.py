"""The survey's outputs: cloud.ply and cloud.las, dem.tif, poses.csv and survey.json, written at once."""

from __future__ import annotations

import csv
import importlib
import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import quat_wxyz
from ..io.atomic import atomic_dir
from ..io.dem import Dem, write_dem
from ..jsonutil import to_jsonable
from .clock import SurveyClock


@dataclass(frozen=True)
class SurveyOutputs:
    """What a survey writes into its folder."""

    points: np.ndarray
    """(N, 3) dense cloud: vehicle frame (m), or site coordinates (the CRS's units) when ``crs`` is set."""
    sigma_z: np.ndarray
    """(N,) vertical 1-sigma of each point, in the same units."""
    dem: Dem
    """The gridded cloud (``gridding.grid_points``)."""
    T_left: np.ndarray
    """(F, 4, 4) every frame's left-camera pose in the same frame (``T_vehicle_left`` or ``T_site_left``)."""
    pose_source: list[str]
    """(F,) where each pose comes from: ``refined`` (a frame the survey used), ``interpolated`` (one
    between them) or ``readings`` (the joint readings')."""
    summary: dict
    """survey.json without its timings (``write_summary`` adds them)."""
    crs: str | None = None
    """The site CRS of points, DEM and poses; None: the vehicle frame."""


def write_survey(out_dir: Path, outputs: SurveyOutputs, clock: SurveyClock, force: bool) -> float:
    """Write every output into ``out_dir`` at once (``atomic_dir``: nothing half-written on an error).

    The ``write`` stage is timed up to survey.json, which is written last with the timings; then
    ``outputs.summary`` gets the ``output`` folder. Returns the survey's wall time.
    """
    t0 = time.perf_counter()
    with atomic_dir(out_dir, force=force) as tmp:
        write_cloud(tmp, outputs.points, outputs.sigma_z, outputs.crs)
        write_dem(tmp / "dem.tif", outputs.dem)
        write_poses(tmp / "poses.csv", outputs.T_left, outputs.pose_source, outputs.crs)
        clock.record("write", time.perf_counter() - t0)
        wall = write_summary(tmp / "survey.json", outputs.summary, clock)
    outputs.summary["output"] = str(out_dir)
    return wall


def write_cloud(out: Path, points: np.ndarray, sigma_z: np.ndarray, crs: str | None = None) -> None:
    """cloud.ply (binary little-endian, x y z float64 + sigma_z float32) and cloud.las (LAS 1.4, laspy).

    The PLY is written with numpy: it is a header and one array, and open3d's import alone costs
    seconds, a large share of a survey's budget; open3d, CloudCompare and PDAL read it. Its doubles
    hold national-grid coordinates to the nanometre. The LAS is point format 6 with a 0.1 mm scale,
    offsets at the cloud's floor, sigma_z as an extra dimension and, in site coordinates, the CRS as
    WKT (what GIS and survey software read).
    """
    import laspy

    frame = f"site coordinates, {crs}" if crs else "vehicle frame, metres"
    rec = np.empty(len(points), dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("sigma_z", "<f4")])
    rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
    rec["sigma_z"] = sigma_z
    header = (
        f"ply\nformat binary_little_endian 1.0\ncomment inspect survey, {frame}\n"
        f"element vertex {len(points)}\nproperty double x\nproperty double y\nproperty double z\n"
        "property float sigma_z\nend_header\n"
    )
    with open(out / "cloud.ply", "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())
    hdr = laspy.LasHeader(point_format=6, version="1.4")
    hdr.scales = np.array([1e-4, 1e-4, 1e-4])
    finite = np.all(np.isfinite(points), axis=1)
    points, sigma_z = points[finite], np.asarray(sigma_z)[finite]  # LAS holds no NaN coordinate
    hdr.offsets = np.floor(points.min(axis=0)) if len(points) else np.zeros(3)
    hdr.add_extra_dim(laspy.ExtraBytesParams(name="sigma_z", type=np.float32, description="vertical 1-sigma"))
    if crs:
        import pyproj

        hdr.add_crs(pyproj.CRS.from_user_input(crs))
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    las.sigma_z = np.asarray(sigma_z, np.float32)
    las.write(str(out / "cloud.las"))


def write_poses(path: Path, T: np.ndarray, source: list[str], crs: str | None = None) -> None:
    """poses.csv, one row per frame of ``T`` (F, 4, 4): the left camera's position and rotation, and its source.

    Vehicle frame: ``frame, tx_m, ty_m, tz_m, qw, qx, qy, qz, source``. Site coordinates: ``frame,
    easting, northing, height, qw, qx, qy, qz, source`` in the CRS's units with 0.1 mm decimals (at
    northing 6,580,000 nine significant digits would be 1 cm).
    """
    q = quat_wxyz(T[:, :3, :3])
    names = ("easting", "northing", "height") if crs else ("tx_m", "ty_m", "tz_m")
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frame", *names, "qw", "qx", "qy", "qz", "source"])
        for k, (t, qk, src) in enumerate(zip(T[:, :3, 3].tolist(), q.tolist(), source, strict=True)):
            pos = [f"{v:.4f}" for v in t] if crs else [f"{v:.9g}" for v in t]
            w.writerow([k, *pos, *(f"{v:.9g}" for v in qk), src])


def write_summary(path: Path, summary: dict, clock: SurveyClock) -> float:
    """Put the timings (writing included) into ``summary`` and write it to ``path``; returns the wall time.

    ``s_per_m2`` is the wall time over ``summary["area_m2"]`` (None without area)."""
    wall = clock.wall_s()
    summary["timings_s"] = clock.timings_s()
    summary["seconds"] = round(wall, 3)
    summary["cpu_s"] = round(clock.cpu_s(), 3)
    area = summary["area_m2"]
    summary["s_per_m2"] = wall / area if area > 0 else None
    path.write_text(json.dumps(to_jsonable(summary), indent=2) + "\n")
    return wall


def prefetch_imports() -> threading.Thread:
    """Import the writers' laspy (0.06-0.14 s) in a background thread, so that ``write_cloud`` finds it.

    A failure is left to ``write_cloud``, whose own import raises it where it belongs. Returns the
    thread (join it before forking: no import may be half done in a child)."""

    def go() -> None:
        try:
            importlib.import_module("laspy")
        except Exception:  # noqa: BLE001  (re-raised by write_cloud's own import)
            pass

    t = threading.Thread(target=go, daemon=True, name="import laspy")
    t.start()
    return t
