"""`inspect export-bag`: a site folder written as a recorder would have recorded it (ROS 1 bag or ROS 2 MCAP).

Stamps are ``EPOCH_NS`` + the site's timestamp_s. Each stereo frame is two PNG CompressedImages, the
right ``RIGHT_LAG_NS`` after the left; a JointState at every frame stamp (that frame's readings), at
every scan stamp (that scan's) and at 50 Hz between them (interpolated); a PointCloud2 per scan; with
survey/gnss.csv, a NavSatFix and an Imu heading per row. Receive times trail the header stamps by a
per-sensor latency, as a recorder's do. Ingesting the bag gives back the site's survey.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from ..errors import InputDataError, ParameterError
from ..io.pcd import read_pcd
from ..io.tables import image_column, read_frames, read_scans
from ..progress import track
from ..rig import V1_STEREO, atomic_write_text, load_rig
from ..site import load_site
from .bagwriter import FORMATS, BagWriter, cloud_points
from .gnss import read_gnss, site_crs

log = logging.getLogger(__name__)

EPOCH_NS = 1_700_000_000 * 1_000_000_000
"""Stamp of the site's timestamp_s = 0 (2023-11-14 22:13:20 UTC)."""
RIGHT_LAG_NS = 2_000_000
"""The right image's stamp after the left's (a free-running stereo pair's trigger skew)."""
SCAN_LEAD_NS = 1_000
"""A scan at the very instant of a frame is stamped this much earlier: the simulator draws a scan's joint
readings apart from a frame's, and one joint stream cannot hold two readings at one instant."""
JOINT_RATE_HZ = 50.0
LATENCY_NS = {"image": 15_000_000, "cloud": 5_000_000, "joints": 1_000_000, "gnss": 20_000_000}
"""Receive time minus header stamp, per sensor kind."""
JOINT_NAMES = ("swing_joint", "boom_joint", "stick_joint", "bucket_joint")
TOPICS = {
    "left": "/camera/left/image_raw/compressed",
    "right": "/camera/right/image_raw/compressed",
    "joints": "/joint_states",
    "gnss": "/gnss/fix",
    "heading": "/gnss/heading",
}
"""The recording's topics; a camera's is :func:`image_topic` (``left`` and ``right`` listed here)."""


def image_topic(camera: str) -> str:
    """The recording's topic of ``camera``'s images (named as the rig names the camera)."""
    return f"/camera/{camera}/image_raw/compressed"


def lidar_topic(name: str) -> str:
    """The recording's topic of LiDAR ``name``'s scans."""
    return f"/{name}/points"


@dataclass(frozen=True)
class ExportResult:
    """What ``export_bag`` wrote."""

    path: Path
    format: str
    messages: int
    bytes_written: int
    ingest_config: dict
    """The ingest config (docs/formats.md keys) that reads this recording back."""
    seconds: float

    def summary(self) -> dict:
        return {
            "out": str(self.path),
            "format": self.format,
            "messages": self.messages,
            "mb": round(self.bytes_written / 1e6, 3),
            "seconds": round(self.seconds, 3),
            "ingest_config": self.ingest_config,
        }


@contextmanager
def _fresh(out: Path, force: bool) -> Iterator[Path]:
    """A path that does not exist yet (the bag writers create their own), moved to ``out`` when the block succeeds."""
    if out.exists() and not force:
        raise ParameterError(f"output exists: {out} (replacing it must be asked for: force)")
    out.parent.mkdir(parents=True, exist_ok=True)
    parent = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    try:
        target = parent / out.name
        yield target
        if out.exists():
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        os.replace(target, out)
    finally:
        shutil.rmtree(parent, ignore_errors=True)


def export_bag(
    site_path: str | Path, out: str | Path, fmt: str = "mcap", force: bool = False
) -> ExportResult:
    """Write the site at ``site_path`` as a recording at ``out``.

    Parameters
    ----------
    site_path
        A site folder (site.yaml, survey/frames.csv, survey/lidar/scans.csv, optional survey/gnss.csv).
    out
        The recording: a ROS 2 bag folder for ``mcap`` and ``sqlite3``, a .bag file for ``ros1``.
    fmt
        One of FORMATS.
    force
        Replace ``out`` when it exists.
    """
    t0 = time.perf_counter()
    if fmt not in FORMATS:
        raise ParameterError(f"format '{fmt}' is not one of {', '.join(FORMATS)}")
    site = load_site(site_path)
    pair = _stereo_pair(site)
    frames = read_frames(site.frames_csv, pair)
    scans = read_scans(site.scans_csv) if site.scans_csv.is_file() else None
    events = _events(site.root, frames, scans, pair)
    gnss = _gnss_events(site)
    events = sorted(events + gnss, key=lambda e: (e[0], e[1]))
    out = Path(out)
    lidars = sorted(set(scans["sensor"])) if scans is not None else []
    with _fresh(out, force) as target, BagWriter(target, fmt) as w:
        for t_log, kind, payload in track(events, "writing recording", total=len(events)):
            topic, msg = _message(w, kind, payload, site.root)
            w.write(topic, t_log, msg)
    size = (
        sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) if out.is_dir() else out.stat().st_size
    )
    cfg = {
        "images": {c: image_topic(c) for c in pair},
        "lidars": {n: lidar_topic(n) for n in lidars},
        "joints": {
            "topic": TOPICS["joints"],
            **dict(zip(("swing", "boom", "stick", "bucket"), JOINT_NAMES, strict=True)),
        },
    }
    if gnss:
        g = _gnss_frame(site)
        cfg["gnss"] = {"topic": TOPICS["gnss"], "heading": TOPICS["heading"]}
        if g.get("geoid_separation_m") is not None:
            cfg["gnss"]["geoid_separation_m"] = float(g["geoid_separation_m"])
        cfg["crs"] = g["crs"]
    if site.roi_vehicle_m is not None:
        cfg["roi_vehicle_m"] = list(site.roi_vehicle_m)
    secs = time.perf_counter() - t0
    log.info("wrote %s (%s, %d messages, %.1f MB) in %.1f s", out, fmt, len(events), size / 1e6, secs)
    return ExportResult(out, fmt, len(events), size, cfg, secs)


def write_ingest_config(path: str | Path, cfg: dict) -> Path:
    """Write an ingest config (the keys of docs/formats.md) as YAML."""
    path = Path(path)
    atomic_write_text(
        path, "# inspect ingest config, see docs/formats.md\n" + yaml.safe_dump(cfg, sort_keys=False)
    )
    return path


def _stereo_pair(site) -> tuple[str, str]:
    """The site rig's stereo pair (version 1's left and right for a rig without one or no rig.yaml)."""
    if not site.rig_path.is_file():
        return V1_STEREO
    return load_rig(site.rig_path).stereo_pair or V1_STEREO


def _events(root: Path, frames, scans, pair: tuple[str, str] = V1_STEREO) -> list[tuple[int, str, tuple]]:
    """Every message to write as (receive time ns, kind, payload), in receive-time order."""
    a, b = (image_column(c) for c in pair)
    ev: list[tuple[int, str, tuple]] = []
    ft = EPOCH_NS + np.round(np.asarray(frames["timestamp_s"]) * 1e9).astype(np.int64)
    fr = np.stack(
        [np.asarray(frames[c], float) for c in ("swing_deg", "boom_deg", "stick_deg", "bucket_deg")], axis=1
    )
    for k, t in enumerate(ft):
        ev.append((int(t) + LATENCY_NS["image"], "image", (pair[0], int(t), frames[a][k])))
        tr = int(t) + RIGHT_LAG_NS
        ev.append((tr + LATENCY_NS["image"], "image", (pair[1], tr, frames[b][k])))
    jt, jr = [ft], [fr]
    if scans is not None and len(scans):
        st = EPOCH_NS + np.round(np.asarray(scans["timestamp_s"]) * 1e9).astype(np.int64)
        st = np.where(np.isin(st, ft), st - SCAN_LEAD_NS, st)
        sr = np.stack(
            [np.asarray(scans[c], float) for c in ("swing_deg", "boom_deg", "stick_deg", "bucket_deg")],
            axis=1,
        )
        for k, t in enumerate(st):
            ev.append((int(t) + LATENCY_NS["cloud"], "cloud", (scans["sensor"][k], int(t), scans["file"][k])))
        # Both LiDARs of one instant share one reading; keep each instant once.
        u, first = np.unique(st, return_index=True)
        jt.append(u)
        jr.append(sr[first])
    t_all = np.concatenate(jt)
    r_all = np.concatenate(jr)
    clash = np.intersect1d(jt[0], jt[1]) if len(jt) > 1 else np.zeros(0, np.int64)
    if clash.size:
        log.warning(
            "%d scan stamps coincide with frame stamps; the frames' joint readings are kept there", clash.size
        )
    t_u, idx = np.unique(t_all, return_index=True)  # the first (the frame's) reading wins at a shared instant
    r_u = r_all[idx]
    step = int(round(1e9 / JOINT_RATE_HZ))
    grid = np.arange(t_u[0], t_u[-1], step, dtype=np.int64) if t_u.size else np.zeros(0, np.int64)
    # The 50 Hz readings keep 1 ms clear of the exact ones (a frame's, a scan's), which stay the readings there.
    near = np.abs(t_u[np.clip(np.searchsorted(t_u, grid), 0, t_u.size - 1)] - grid)
    near = np.minimum(near, np.abs(t_u[np.clip(np.searchsorted(t_u, grid) - 1, 0, t_u.size - 1)] - grid))
    grid = grid[near > 1_000_000]
    fill = (
        np.stack([np.interp(grid, t_u, r_u[:, c]) for c in range(4)], axis=1)
        if grid.size
        else np.zeros((0, 4))
    )
    jt_all = np.concatenate([t_u, grid])
    jr_all = np.concatenate([r_u, fill])
    for t, r in zip(jt_all, jr_all, strict=True):
        ev.append((int(t) + LATENCY_NS["joints"], "joints", (int(t), r)))
    return ev


def _message(w: BagWriter, kind: str, payload: tuple, root: Path):
    if kind == "image":
        cam, t, rel = payload
        f = root / "survey" / rel
        try:
            data = f.read_bytes()
        except OSError as err:
            raise InputDataError(f"cannot read image {f} ({err.strerror})") from err
        if data[:8] != b"\x89PNG\r\n\x1a\n":
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise InputDataError(f"{f}: not an image")
            data = cv2.imencode(".png", img)[1].tobytes()
        topic = image_topic(cam)
        return topic, w.compressed_image(t, data, "mono8; png compressed", f"camera_{cam}", topic)
    if kind == "cloud":
        sensor, t, rel = payload
        topic = lidar_topic(sensor)
        cols = read_pcd(root / "survey" / "lidar" / rel)
        return topic, w.cloud(t, cloud_points(cols), sensor, topic)
    if kind == "joints":
        t, r = payload
        topic = TOPICS["joints"]
        return topic, w.joint_state(t, list(JOINT_NAMES), np.radians(r), topic)
    if kind == "fix":
        t, lat, lon, h, fix, cov = payload
        return TOPICS["gnss"], w.navsat_fix(t, lat, lon, h, fix, cov, TOPICS["gnss"])
    if kind == "heading":
        t, yaw, var = payload
        return TOPICS["heading"], w.imu_heading(t, yaw, var, TOPICS["heading"])
    raise AssertionError(kind)


def _gnss_frame(site) -> dict:
    """What gnss.csv's coordinates are: site.yaml's ``gnss`` entry (an ingested site), else the site's CRS
    (docs/formats.md, "Site coordinates"), heights orthometric when the site states its geoid separation."""
    g = site.meta.get("gnss")
    if isinstance(g, dict) and g.get("crs"):
        return g
    if not site.crs:
        raise InputDataError(
            f"{site.root / 'site.yaml'}: survey/gnss.csv needs the site's crs (or a gnss entry with its crs)"
        )
    orthometric = site.geoid_separation_m is not None
    return {
        "crs": site.crs,
        "heights": "orthometric" if orthometric else "ellipsoidal",
        "geoid_separation_m": site.geoid_separation_m,
    }


def _gnss_events(site) -> list[tuple[int, str, tuple]]:
    """NavSatFix and Imu heading messages from survey/gnss.csv, converted back from the site CRS."""
    f = site.root / "survey" / "gnss.csv"
    if not f.is_file():
        return []
    g = _gnss_frame(site)
    t = read_gnss(f)
    crs = site_crs(str(g["crs"]))
    N = float(g.get("geoid_separation_m") or 0.0) if g.get("heights") == "orthometric" else 0.0
    ok = np.isfinite(t["easting"]) & np.isfinite(t["northing"])
    n = len(t["timestamp_s"])
    lat = np.full(n, np.nan)
    lon = np.full(n, np.nan)
    cov = np.full((n, 3, 3), np.nan)
    gamma = np.zeros(n)
    if ok.any():
        lat[ok], lon[ok] = crs.wgs84_from_grid(t["easting"][ok], t["northing"][ok])
        # The inverse of ingest's propagation: grid sigmas (CRS units) back to a ground ENU covariance (m2).
        Jinv = np.linalg.inv(crs.grid_jacobian(lat[ok], lon[ok]))
        C = np.zeros((int(ok.sum()), 2, 2))
        C[:, 0, 0] = t["sigma_easting"][ok] ** 2
        C[:, 1, 1] = t["sigma_northing"][ok] ** 2
        cov[ok, :2, :2] = Jinv @ C @ np.swapaxes(Jinv, 1, 2)
        cov[ok, 2, :2] = cov[ok, :2, 2] = 0.0
        cov[ok, 2, 2] = (t["sigma_height"][ok] * crs.metres_per_unit) ** 2
        gamma[ok] = crs.projection_factors(lat[ok], lon[ok])[0]
    h = t["height"] * crs.metres_per_unit + N
    stamps = EPOCH_NS + np.round(np.asarray(t["timestamp_s"]) * 1e9).astype(np.int64)
    yaw = np.radians(90.0 - (t["heading_deg"] + gamma))
    var = np.radians(t["sigma_heading_deg"]) ** 2
    ev = []
    for k, st in enumerate(stamps):
        st = int(st)
        ev.append((st + LATENCY_NS["gnss"], "fix", (st, lat[k], lon[k], h[k], int(t["fix"][k]), cov[k])))
        if np.isfinite(t["heading_deg"][k]):
            ev.append((st + LATENCY_NS["gnss"], "heading", (st, yaw[k], var[k])))
    return ev
