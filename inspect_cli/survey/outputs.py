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
    """(N, 3) dense cloud, vehicle frame, metres."""
    sigma_z: np.ndarray
    """(N,) vertical 1-sigma of each point, metres."""
    dem: Dem
    """The gridded cloud (``gridding.grid_points``)."""
    T_vehicle_left: np.ndarray
    """(F, 4, 4) every frame's left-camera pose."""
    pose_source: list[str]
    """(F,) where each pose comes from: ``refined`` (a frame the survey used), ``interpolated`` (one
    between them) or ``readings`` (the joint readings')."""
    summary: dict
    """survey.json without its timings (``write_summary`` adds them)."""


def write_survey(out_dir: Path, outputs: SurveyOutputs, clock: SurveyClock, force: bool) -> float:
    """Write every output into ``out_dir`` at once (``atomic_dir``: nothing half-written on an error).

    The ``write`` stage is timed up to survey.json, which is written last with the timings; then
    ``outputs.summary`` gets the ``output`` folder. Returns the survey's wall time.
    """
    t0 = time.perf_counter()
    with atomic_dir(out_dir, force=force) as tmp:
        write_cloud(tmp, outputs.points, outputs.sigma_z)
        write_dem(tmp / "dem.tif", outputs.dem)
        write_poses(tmp / "poses.csv", outputs.T_vehicle_left, outputs.pose_source)
        clock.record("write", time.perf_counter() - t0)
        wall = write_summary(tmp / "survey.json", outputs.summary, clock)
    outputs.summary["output"] = str(out_dir)
    return wall


def write_cloud(out: Path, points: np.ndarray, sigma_z: np.ndarray) -> None:
    """cloud.ply (binary little-endian, x y z float64 + sigma_z float32) and cloud.las (laspy, 0.1 mm scale).

    The PLY is written with numpy: it is a header and one array, and open3d's import alone costs
    seconds, a large share of a survey's budget; open3d, CloudCompare and PDAL read it.
    """
    import laspy

    rec = np.empty(len(points), dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("sigma_z", "<f4")])
    rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
    rec["sigma_z"] = sigma_z
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment inspect survey, vehicle frame, metres\n"
        f"element vertex {len(points)}\nproperty double x\nproperty double y\nproperty double z\n"
        "property float sigma_z\nend_header\n"
    )
    with open(out / "cloud.ply", "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())
    hdr = laspy.LasHeader(point_format=0, version="1.2")
    hdr.scales = np.array([1e-4, 1e-4, 1e-4])
    hdr.offsets = np.floor(points.min(axis=0)) if len(points) else np.zeros(3)
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    las.write(str(out / "cloud.las"))


def write_poses(path: Path, T: np.ndarray, source: list[str]) -> None:
    """poses.csv: ``frame, tx_m, ty_m, tz_m, qw, qx, qy, qz, source``, one row per frame of ``T`` (F, 4, 4)."""
    q = quat_wxyz(T[:, :3, :3])
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frame", "tx_m", "ty_m", "tz_m", "qw", "qx", "qy", "qz", "source"])
        for k, (t, qk, src) in enumerate(zip(T[:, :3, 3].tolist(), q.tolist(), source, strict=True)):
            w.writerow([k, *(f"{v:.9g}" for v in (*t, *qk)), src])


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
