"""Writing what a recording gave into site folders (docs/formats.md), and a job folder over several stations.

Images and scans are decoded into a staging folder while the recording is read (one pass, little memory);
here they are moved to their final names, beside the index tables, site.yaml, rig.yaml and the design.
Everything happens inside the caller's temporary folder, which becomes the output only when all is written.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .. import __version__
from ..io.tables import SCAN_COLUMNS, frame_columns, write_table
from ..rig import V1_STEREO, atomic_write_text, load_rig
from ..site import SITE_SCHEMA_VERSION, write_site_yaml

FRAME_DESCRIPTION = {
    "vehicle": "x forward, y left, z up; origin on the swing axis at ground level",
    "cameras": "OpenCV: x right, y down, z forward",
    "lidars": "z = spin axis",
}


@dataclass(frozen=True)
class StationData:
    """What goes into one site folder: the frames and scans of one stationary sweep."""

    name: str
    """Folder and site name."""
    origin_ns: int
    """The sweep's time origin (its first frame or scan), ns since the epoch: timestamp_s = 0 there."""
    frame_ns: np.ndarray
    """Stamps of the frames ``(F,)``, ns since the epoch."""
    frame_readings_deg: np.ndarray
    """Joint readings ``(F, 4)`` at the frames (swing, boom, stick, bucket), frames.csv convention."""
    frame_images: tuple[tuple[Path, Path], ...]
    """Staged left and right PNG of each frame."""
    scan_ns: np.ndarray
    """Stamps of the scans ``(S,)``, ns since the epoch."""
    scan_sensor: tuple[str, ...]
    """LiDAR name of each scan."""
    scan_readings_deg: np.ndarray
    """Joint readings ``(S, 4)`` at the scans."""
    scan_files: tuple[Path, ...]
    """Staged PCD of each scan."""
    gnss_rows: list | None = None
    """Rows of survey/gnss.csv (already relative to ``origin_ns``), or None without GNSS."""


def write_station(
    root: Path,
    data: StationData,
    *,
    rig_path: Path,
    design: Path | None,
    roi_vehicle_m: tuple[float, float, float, float] | None,
    sensors: list[str],
    recorded: dict,
    gnss_meta: dict | None,
    gnss_columns: tuple[str, ...] = (),
    cameras: tuple[str, str] = V1_STEREO,
) -> None:
    """Write one complete site folder at ``root`` (inside the caller's temporary output).

    ``cameras``: the stereo pair (reference, other) the frames' images are of; they go to ``survey/<camera>/``
    and frames.csv's ``image_<camera>`` columns.
    """
    survey = root / "survey"
    for d in (*cameras, "lidar"):
        (survey / d).mkdir(parents=True, exist_ok=True)
    rows = []
    for k, (t, r, (left, right)) in enumerate(
        zip(data.frame_ns, data.frame_readings_deg, data.frame_images, strict=True)
    ):
        names = (f"{cameras[0]}/{k:06d}.png", f"{cameras[1]}/{k:06d}.png")
        os.replace(left, survey / names[0])
        os.replace(right, survey / names[1])
        rows.append([k, (int(t) - data.origin_ns) / 1e9, *map(float, r), *names])
    write_table(survey / "frames.csv", frame_columns(cameras), rows)
    scan_rows = []
    count: dict[str, int] = {}
    for k, (t, sensor, r, f) in enumerate(
        zip(data.scan_ns, data.scan_sensor, data.scan_readings_deg, data.scan_files, strict=True)
    ):
        i = count.get(sensor, 0)
        count[sensor] = i + 1
        name = f"{sensor}_{i:06d}.pcd"
        os.replace(f, survey / "lidar" / name)
        scan_rows.append([k, (int(t) - data.origin_ns) / 1e9, sensor, name, *map(float, r)])
    write_table(survey / "lidar" / "scans.csv", SCAN_COLUMNS, scan_rows)
    index = {"frames": "survey/frames.csv", "lidar": "survey/lidar/scans.csv"}
    if data.gnss_rows is not None:
        write_table(survey / "gnss.csv", gnss_columns, data.gnss_rows)
        index["gnss"] = "survey/gnss.csv"
    shutil.copyfile(rig_path, root / "rig.yaml")
    # With GNSS fixes in the site CRS and the antenna's place on the cabin in the rig, the survey places
    # the vehicle itself (inspect_cli/placement.py): the site is in the CRS, no T_site_vehicle is guessed.
    # Without the antenna's place the site stays in the vehicle frame (the fixes are kept for later).
    placed = gnss_meta is not None and "T_cabin_gnss" in (load_rig(rig_path).transforms)
    meta = {
        "schema_version": SITE_SCHEMA_VERSION,
        "name": data.name,
        "units": "metre",
        "frames": FRAME_DESCRIPTION,
        "crs": gnss_meta["crs"] if placed else None,
        "sensors": sensors,
    }
    if not placed:
        meta["T_site_vehicle"] = np.eye(4).tolist()
    elif gnss_meta.get("geoid_separation_m") is not None:
        meta["geoid_separation_m"] = gnss_meta["geoid_separation_m"]
    if roi_vehicle_m is not None:
        meta["roi_vehicle_m"] = dict(
            zip(("xmin", "xmax", "ymin", "ymax"), map(float, roi_vehicle_m), strict=True)
        )
    meta["survey"] = index
    if design is not None:
        meta["design"] = copy_design(design, root)
    meta["recorded"] = {
        **recorded,
        "origin_ns": int(data.origin_ns),
        "generator": f"inspect {__version__} ingest",
    }
    if gnss_meta is not None:
        meta["gnss"] = gnss_meta
    write_site_yaml(root, meta)


def copy_design(design: Path, root: Path) -> str:
    """Copy the design into ``root/design/`` as ``design<suffix>``; returns its path relative to ``root``."""
    rel = f"design/design{design.suffix.lower()}"
    (root / "design").mkdir(exist_ok=True)
    shutil.copyfile(design, root / rel)
    return rel


def write_job(
    root: Path, name: str, stations: list[str], crs: str | None, design: Path | None, recorded: dict
) -> None:
    """The job file SITE/site.yaml over station folders (``kind: job``)."""
    meta = {
        "schema_version": SITE_SCHEMA_VERSION,
        "kind": "job",
        "name": name,
        "crs": crs,
        "stations": stations,
    }
    if design is not None:
        meta["design"] = copy_design(design, root)
    meta["recorded"] = {**recorded, "generator": f"inspect {__version__} ingest"}
    atomic_write_text(
        root / "site.yaml",
        "# inspect job (stations), see docs/formats.md\n" + yaml.safe_dump(meta, sort_keys=False),
    )
