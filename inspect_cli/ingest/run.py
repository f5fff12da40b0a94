"""`inspect ingest`: a ROS recording (ROS 1 bag, ROS 2 bag, MCAP) into a site folder, or a job of stations.

rec = Recording(paths)                -> messages (ingest/bag.py)
collect(rec, cfg, staging)            -> images/scans staged, joints/fixes as arrays (ingest/collect.py)
match_stereo, interpolate             -> frames and scans with joint readings (ingest/sync.py)
gnss_rows                             -> fixes in the site CRS (ingest/gnss.py)
segment                               -> stationary sweeps (ingest/stations.py)
write_station / write_job             -> SITE/ (ingest/write.py), atomically
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputDataError, ParameterError
from ..io.atomic import atomic_dir
from ..rig import load_rig
from .bag import Recording
from .collect import Collected, collect
from .config import IngestConfig
from .gnss import GNSS_COLUMNS, at_times, gnss_meta, project_fixes, site_crs
from .joints import readings_deg
from .sync import interpolate, match_stereo
from .write import StationData, write_station

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StationSummary:
    """One site folder written."""

    name: str
    frames: int
    scans: int
    fixes: int
    start_s: float
    """First frame or scan, s since the recording's first message."""
    duration_s: float


@dataclass(frozen=True)
class IngestResult:
    """What ``run`` wrote."""

    root: Path
    kind: str
    """``site`` (one sweep) or ``job`` (several stations, each a site folder)."""
    stations: tuple[StationSummary, ...]
    dropped: Mapping[str, int]
    """Frames, images and scans left out, by reason."""
    warnings: tuple[str, ...]
    messages: int
    """Messages read from the recording."""
    bytes_read: int
    """Size of the recording's files."""
    seconds: float

    @property
    def frames(self) -> int:
        return sum(s.frames for s in self.stations)

    @property
    def scans(self) -> int:
        return sum(s.scans for s in self.stations)

    @property
    def fixes(self) -> int:
        return sum(s.fixes for s in self.stations)

    def summary(self) -> dict:
        return {
            "out": str(self.root),
            "kind": self.kind,
            "stations": len(self.stations),
            "frames": self.frames,
            "scans": self.scans,
            "fixes": self.fixes,
            "dropped": dict(self.dropped),
            "per_station": [s.__dict__ for s in self.stations],
            "warnings": list(self.warnings),
            "messages": self.messages,
            "mb_read": round(self.bytes_read / 1e6, 3),
            "seconds": round(self.seconds, 3),
            "mb_per_s": round(self.bytes_read / 1e6 / max(self.seconds, 1e-9), 3),
        }


def run(
    paths: Iterable[str | Path],
    out: str | Path,
    rig_path: str | Path,
    cfg: IngestConfig,
    force: bool = False,
) -> IngestResult:
    """Ingest the recording ``paths`` (one recording, possibly split) into ``out``, written atomically.

    Parameters
    ----------
    paths
        ROS 1 .bag files (a split recording), or ROS 2 bag folders / .mcap / .db3 files.
    out
        Site folder to create (a job folder when the recording holds several stationary sweeps).
    rig_path
        rig.yaml of the machine: copied into each site, and its camera and LiDAR names and image sizes
        checked against the topics.
    cfg
        Topic mapping and time handling.
    force
        Replace ``out`` when it exists.
    """
    t_start = time.perf_counter()
    paths = [Path(p) for p in paths]
    out = Path(out)
    if out.exists() and not force:
        raise ParameterError(f"output folder exists: {out} (replacing it must be asked for: force)")
    rig_path = Path(rig_path)
    rig = load_rig(rig_path)
    _check_names(cfg, rig)
    if cfg.design is not None and not cfg.design.is_file():
        raise InputDataError(f"design file not found: {cfg.design}")
    image_size = {n: tuple(rig.camera(n).resolution) for n in cfg.images}
    crs = site_crs(cfg.crs) if cfg.crs else None
    gnss_gap = int(round(cfg.max_gnss_gap_s * 1e9))
    dropped: dict[str, int] = {}
    with atomic_dir(out, force=force) as tmp:
        staging = tmp / ".staging"
        with Recording(paths) as rec:
            bytes_read = rec.size_bytes
            got = collect(rec, cfg, staging, image_size)
            recorded = {"files": [str(p) for p in paths], "topics": cfg.topics()}
        _check_not_empty(got, cfg)
        warnings = list(got.warnings)
        frame_ns, frame_files = _stereo_frames(got, cfg, dropped, warnings)
        frame_r, ok_f = _readings_at(got, frame_ns, cfg, rig.boom_joint.imu_offset_deg)
        _drop(dropped, "frames with a joint-reading gap", ~ok_f, warnings, cfg.max_joint_gap_s)
        scan_ns, scan_sensor, scan_files = _scans(got)
        scan_r, ok_s = _readings_at(got, scan_ns, cfg, rig.boom_joint.imu_offset_deg)
        _drop(dropped, "scans with a joint-reading gap", ~ok_s, warnings, cfg.max_joint_gap_s)
        track = None
        if got.fixes is not None and crs is not None:
            track = project_fixes(got.fixes, got.headings, crs, cfg.geoid_separation_m, gnss_gap)
            warnings += track.warnings
            okg_f = at_times(track, frame_ns, gnss_gap)[1]
            _drop(dropped, "frames with a GNSS gap", ok_f & ~okg_f, warnings, cfg.max_gnss_gap_s)
            ok_f &= okg_f
            okg_s = at_times(track, scan_ns, gnss_gap)[1]
            _drop(dropped, "scans with a GNSS gap", ok_s & ~okg_s, warnings, cfg.max_gnss_gap_s)
            ok_s &= okg_s
        frame_ns, frame_r = frame_ns[ok_f], frame_r[ok_f]
        frame_files = tuple(f for f, k in zip(frame_files, ok_f, strict=True) if k)
        scan_ns, scan_r = scan_ns[ok_s], scan_r[ok_s]
        scan_sensor = tuple(s for s, k in zip(scan_sensor, ok_s, strict=True) if k)
        scan_files = tuple(f for f, k in zip(scan_files, ok_s, strict=True) if k)
        if frame_ns.size == 0 and scan_ns.size == 0:
            raise InputDataError(
                f"{', '.join(map(str, paths))}: no frame or scan left to write ({_reasons(dropped)})"
            )
        origin = sweep_origin(frame_ns, scan_ns)
        data = StationData(
            name=out.name,
            origin_ns=origin,
            frame_ns=frame_ns,
            frame_readings_deg=frame_r,
            frame_images=frame_files,
            scan_ns=scan_ns,
            scan_sensor=scan_sensor,
            scan_readings_deg=scan_r,
            scan_files=scan_files,
            gnss_rows=None if track is None else track.rows(origin),
        )
        sensors = [*cfg.images, *cfg.lidars]
        write_station(
            tmp,
            data,
            rig_path=rig_path,
            design=cfg.design,
            roi_vehicle_m=cfg.roi_vehicle_m,
            sensors=sensors,
            recorded=recorded,
            gnss_meta=None if track is None else gnss_meta(crs, cfg.geoid_separation_m),
            gnss_columns=GNSS_COLUMNS,
        )
        stations = (_summary(data, rec_start=got.start_ns),)
        shutil.rmtree(staging, ignore_errors=True)
    secs = time.perf_counter() - t_start
    log.info("ingested %s into %s in %.1f s", ", ".join(map(str, paths)), out, secs)
    return IngestResult(out, "site", stations, dropped, tuple(warnings), got.messages, bytes_read, secs)


def sweep_origin(frame_ns: np.ndarray, scan_ns: np.ndarray) -> int:
    """timestamp_s = 0 of a sweep: its first stereo frame (its first scan when it has no frame).

    Scans before the first frame get negative times; the frames keep the stamps' differences exactly.
    """
    return int(frame_ns.min()) if frame_ns.size else int(scan_ns.min())


def _check_names(cfg: IngestConfig, rig) -> None:
    if cfg.images and set(cfg.images) != {"left", "right"}:
        raise ParameterError(f"images: give the cameras left and right (got {', '.join(sorted(cfg.images))})")
    bad = sorted(set(cfg.lidars) - set(rig.lidars))
    if bad:
        raise ParameterError(
            f"lidars: {', '.join(bad)} not in rig '{rig.name}' (its LiDARs: {', '.join(sorted(rig.lidars)) or 'none'})"
        )
    if (cfg.images or cfg.lidars) and not cfg.joints_topic:
        raise ParameterError(
            "images and scans need the joint readings: give the JointState topic (joints.topic)"
        )


def _check_not_empty(got: Collected, cfg: IngestConfig) -> None:
    window = ""
    if cfg.start_s is not None or cfg.end_s is not None:
        window = (
            f" between {cfg.start_s or 0:g} s and {'the end' if cfg.end_s is None else f'{cfg.end_s:g} s'}"
        )
    for s in (*got.images.values(), *got.clouds.values(), got.joints, got.fixes, got.headings, got.odometry):
        if s is not None and s.stamps_ns.size == 0:
            raise InputDataError(f"topic {s.topic}: no message{window}")


def _stereo_frames(
    got: Collected, cfg: IngestConfig, dropped: dict, warnings: list
) -> tuple[np.ndarray, tuple]:
    if not got.images:
        return np.zeros(0, np.int64), ()
    left, right = got.images["left"], got.images["right"]
    m = match_stereo(left.stamps_ns, right.stamps_ns, int(round(cfg.stereo_tolerance_s * 1e9)))
    for side, k in (("left", m.unmatched_left), ("right", m.unmatched_right)):
        if k:
            dropped[f"{side} images without a partner"] = k
            msg = f"{k} {side} image(s) have no partner within {cfg.stereo_tolerance_s * 1e3:g} ms; left out"
            log.warning(msg)
            warnings.append(msg)
    return left.stamps_ns[m.left], tuple(
        (left.files[i], right.files[j]) for i, j in zip(m.left, m.right, strict=True)
    )


def _scans(got: Collected) -> tuple[np.ndarray, tuple[str, ...], tuple[Path, ...]]:
    items = sorted(
        (
            (int(t), name, f)
            for name, s in got.clouds.items()
            for t, f in zip(s.stamps_ns, s.files, strict=True)
        ),
        key=lambda x: (x[0], x[1]),
    )
    return (
        np.asarray([x[0] for x in items], np.int64),
        tuple(x[1] for x in items),
        tuple(x[2] for x in items),
    )


def _readings_at(got: Collected, t_ns: np.ndarray, cfg: IngestConfig, boom_offset_deg: float):
    if got.joints is None:
        return np.zeros((t_ns.size, 4)), np.zeros(t_ns.size, bool)
    r = readings_deg(got.joints.values["positions_rad"], cfg.roles, boom_offset_deg)
    return interpolate(got.joints.stamps_ns, r, t_ns, int(round(cfg.max_joint_gap_s * 1e9)))


def _drop(dropped: dict, reason: str, mask: np.ndarray, warnings: list, gap_s: float) -> None:
    k = int(np.count_nonzero(mask))
    if k:
        dropped[reason] = dropped.get(reason, 0) + k
        msg = f"{k} {reason} (none within {gap_s:g} s on both sides, or outside the readings); left out"
        log.warning(msg)
        warnings.append(msg)


def _reasons(dropped: Mapping[str, int]) -> str:
    return "; ".join(f"{v} {k}" for k, v in dropped.items()) or "the mapped topics hold none"


def _summary(d: StationData, rec_start: int) -> StationSummary:
    t = np.concatenate([d.frame_ns, d.scan_ns])
    return StationSummary(
        name=d.name,
        frames=int(d.frame_ns.size),
        scans=int(d.scan_ns.size),
        fixes=len(d.gnss_rows or []),
        start_s=(int(t.min()) - rec_start) / 1e9,
        duration_s=(int(t.max()) - int(t.min())) / 1e9,
    )
