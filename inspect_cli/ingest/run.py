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
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import InputDataError, ParameterError
from ..io.atomic import atomic_dir
from ..io.gnss import GNSS_COLUMNS
from ..rig import V1_STEREO, load_rig
from .bag import Recording
from .collect import Collected, collect
from .config import IngestConfig
from .gnss import GnssTrack, at_times, gnss_meta, project_fixes, site_crs
from .joints import readings_deg
from .stations import Segmentation, Sweep, segment
from .sync import interpolate, match_stereo
from .write import StationData, write_job, write_station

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
            "per_station": [asdict(s) for s in self.stations],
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
        Site folder to create; a job folder of station site folders when the recording holds several
        stationary sweeps.
    rig_path
        rig.yaml of the machine: copied into each site; its camera and LiDAR names and image sizes are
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
    pair = _check_names(cfg, rig)
    if cfg.design is not None and not cfg.design.is_file():
        raise InputDataError(f"design file not found: {cfg.design}")
    crs = site_crs(cfg.crs) if cfg.crs else None
    image_size = {n: tuple(rig.camera(n).resolution) for n in cfg.images}
    with atomic_dir(out, force=force) as tmp:
        staging = tmp / ".staging"
        with Recording(paths) as rec:
            bytes_read = rec.size_bytes
            got = collect(rec, cfg, staging, image_size)
        _check_not_empty(got, cfg)
        tl = _timeline(got, cfg, rig, crs, pair)
        seg = _segment(got, tl, cfg, rig, crs)
        where = ", ".join(map(str, paths))
        if seg.method != "none" and not seg.sweeps:
            raise InputDataError(
                f"{where}: no stationary sweep of {cfg.stations.min_duration_s:g} s or more: the machine moves "
                f"(judged by {seg.method}) through the {(seg.span_ns[1] - seg.span_ns[0]) / 1e9:.1f} s recorded"
            )
        recorded = {"files": [str(p) for p in paths], "topics": cfg.topics()}
        parts = _stations(tl, seg, out.name)
        if not parts:
            raise InputDataError(f"{where}: no frame or scan left to write ({_reasons(tl.dropped)})")
        kind = "site" if len(parts) == 1 else "job"
        for data, sweep in parts:
            write_station(
                tmp if kind == "site" else tmp / data.name,
                data,
                rig_path=rig_path,
                design=cfg.design,
                roi_vehicle_m=cfg.roi_vehicle_m,
                sensors=[*cfg.images, *cfg.lidars],
                cameras=pair,
                recorded=recorded,
                gnss_meta=None if tl.track is None else gnss_meta(crs, cfg.geoid_separation_m, sweep),
                gnss_columns=GNSS_COLUMNS,
            )
        if kind == "job":
            write_job(tmp, out.name, [d.name for d, _ in parts], cfg.crs, cfg.design, recorded)
        shutil.rmtree(staging, ignore_errors=True)
    secs = time.perf_counter() - t_start
    stations = tuple(_summary(d, got.start_ns) for d, _ in parts)
    log.info("ingested %s into %s (%s, %d station(s)) in %.1f s", where, out, kind, len(stations), secs)
    return IngestResult(out, kind, stations, tl.dropped, tuple(tl.warnings), got.messages, bytes_read, secs)


@dataclass(frozen=True)
class _Timeline:
    """Frames and scans with their joint readings, the GNSS track, and what was left out on the way."""

    frame_ns: np.ndarray
    frame_r: np.ndarray
    frame_files: tuple[tuple[Path, Path], ...]
    scan_ns: np.ndarray
    scan_sensor: tuple[str, ...]
    scan_r: np.ndarray
    scan_files: tuple[Path, ...]
    track: GnssTrack | None
    dropped: dict
    warnings: list


def _timeline(got: Collected, cfg: IngestConfig, rig, crs, pair: tuple[str, str]) -> _Timeline:
    dropped: dict[str, int] = {}
    warnings = list(got.warnings)
    boom_off = rig.boom_joint.imu_offset_deg
    frame_ns, frame_files = _stereo_frames(got, cfg, dropped, warnings, pair)
    frame_r, ok_f = _readings_at(got, frame_ns, cfg, boom_off)
    _drop(dropped, "frames with a joint-reading gap", ~ok_f, warnings, cfg.max_joint_gap_s)
    scan_ns, scan_sensor, scan_files = _scans(got)
    scan_r, ok_s = _readings_at(got, scan_ns, cfg, boom_off)
    _drop(dropped, "scans with a joint-reading gap", ~ok_s, warnings, cfg.max_joint_gap_s)
    track = None
    if got.fixes is not None:
        gap = int(round(cfg.max_gnss_gap_s * 1e9))
        track = project_fixes(got.fixes, got.headings, crs, cfg.geoid_separation_m, gap)
        warnings += track.warnings
        okg_f = at_times(track, frame_ns, gap)[1]
        _drop(dropped, "frames with a GNSS gap", ok_f & ~okg_f, warnings, cfg.max_gnss_gap_s)
        ok_f &= okg_f
        okg_s = at_times(track, scan_ns, gap)[1]
        _drop(dropped, "scans with a GNSS gap", ok_s & ~okg_s, warnings, cfg.max_gnss_gap_s)
        ok_s &= okg_s
    return _Timeline(
        frame_ns=frame_ns[ok_f],
        frame_r=frame_r[ok_f],
        frame_files=tuple(f for f, k in zip(frame_files, ok_f, strict=True) if k),
        scan_ns=scan_ns[ok_s],
        scan_sensor=tuple(s for s, k in zip(scan_sensor, ok_s, strict=True) if k),
        scan_r=scan_r[ok_s],
        scan_files=tuple(f for f, k in zip(scan_files, ok_s, strict=True) if k),
        track=track,
        dropped=dropped,
        warnings=warnings,
    )


def _segment(got: Collected, tl: _Timeline, cfg: IngestConfig, rig, crs) -> Segmentation:
    """The sweeps, from the GNSS arc (metres) and the odometry.

    The arc turns with the cabin's yaw from the GNSS heading when there is one (a tenth of a degree), else
    with the swing readings (the encoder's 2 degrees, and the config's sign and offset).
    """
    kw: dict = {}
    if tl.track is not None and len(tl.track):
        tr = tl.track
        if got.headings is not None:
            # The cabin's own yaw (ENU angle, grid): the antenna is fixed on the cabin, whatever the swing reads.
            angle = np.radians(90.0 - tr.heading_deg)
            angle_sigma = np.radians(np.nan_to_num(tr.sigma_heading_deg, nan=0.0))
        elif got.joints is not None:
            r = readings_deg(got.joints.values["positions_rad"], cfg.roles, rig.boom_joint.imu_offset_deg)
            swing, _ = interpolate(
                got.joints.stamps_ns, r[:, 0], tr.t_ns, int(round(cfg.max_joint_gap_s * 1e9))
            )
            angle = np.radians(swing + rig.arm.swing_offset_deg)
            angle_sigma = np.radians(cfg.stations.swing_sigma_deg)
        else:
            angle, angle_sigma = np.zeros(len(tr)), 0.0  # nothing turns the antenna: parked means still
        kw = dict(
            fix_t_ns=tr.t_ns,
            fix_en=np.stack([tr.easting, tr.northing], 1) * crs.metres_per_unit,
            fix_sigma=np.hypot(tr.sigma_easting, tr.sigma_northing) / np.sqrt(2) * crs.metres_per_unit,
            fix_swing_rad=angle,
            fix_angle_sigma_rad=angle_sigma,
        )
    if got.odometry is not None:
        kw |= dict(
            odom_t_ns=got.odometry.stamps_ns,
            odom_speed_mps=got.odometry.values["speed_mps"],
            odom_yaw_rate_rad_s=got.odometry.values["yaw_rate_rad_s"],
        )
    seg = segment(cfg.stations, **kw)
    if seg.method != "none":
        log.info(
            "%d stationary sweep(s) (by %s); %.1f s of %.1f s moving or too short",
            len(seg.sweeps),
            seg.method,
            seg.moving_s,
            (seg.span_ns[1] - seg.span_ns[0]) / 1e9,
        )
    return seg


def _stations(tl: _Timeline, seg: Segmentation, name: str) -> list[tuple[StationData, Sweep | None]]:
    """One StationData per sweep holding a frame or a scan (all of them when nothing tells driving)."""
    if seg.method == "none":
        f_of = np.zeros(tl.frame_ns.size, np.int64)
        s_of = np.zeros(tl.scan_ns.size, np.int64)
        sweeps: list[Sweep | None] = [None]
    else:
        f_of, s_of = seg.sweep_of(tl.frame_ns), seg.sweep_of(tl.scan_ns)
        sweeps = list(seg.sweeps)
        _drop(tl.dropped, "frames while moving", f_of < 0, tl.warnings, None)
        _drop(tl.dropped, "scans while moving", s_of < 0, tl.warnings, None)
    held = [k for k in range(len(sweeps)) if np.any(f_of == k) or np.any(s_of == k)]
    if len(held) < len(sweeps):
        msg = f"{len(sweeps) - len(held)} stationary sweep(s) hold no frame or scan; left out"
        log.warning(msg)
        tl.warnings.append(msg)
    parts = []
    for i, k in enumerate(held):
        fs, ss = f_of == k, s_of == k
        origin = sweep_origin(tl.frame_ns[fs], tl.scan_ns[ss])
        rows = None
        if tl.track is not None:
            sw = sweeps[k]
            keep = (
                np.ones(len(tl.track), bool)
                if sw is None
                else (tl.track.t_ns >= sw.start_ns) & (tl.track.t_ns <= sw.end_ns)
            )
            rows = tl.track.rows(origin, keep)
        data = StationData(
            name=name if len(held) == 1 else f"station-{i + 1:02d}",
            origin_ns=origin,
            frame_ns=tl.frame_ns[fs],
            frame_readings_deg=tl.frame_r[fs],
            frame_images=tuple(f for f, m in zip(tl.frame_files, fs, strict=True) if m),
            scan_ns=tl.scan_ns[ss],
            scan_sensor=tuple(x for x, m in zip(tl.scan_sensor, ss, strict=True) if m),
            scan_readings_deg=tl.scan_r[ss],
            scan_files=tuple(f for f, m in zip(tl.scan_files, ss, strict=True) if m),
            gnss_rows=rows,
        )
        parts.append((data, sweeps[k]))
    return parts


def sweep_origin(frame_ns: np.ndarray, scan_ns: np.ndarray) -> int:
    """timestamp_s = 0 of a sweep: its first stereo frame (its first scan when it has no frame).

    Scans before the first frame get negative times; the frames keep the stamps' differences exactly.
    """
    return int(frame_ns.min()) if frame_ns.size else int(scan_ns.min())


def _check_names(cfg: IngestConfig, rig) -> tuple[str, str]:
    """The stereo pair the images are of (the rig's; version 1's left and right when it names none)."""
    pair = rig.stereo_pair or V1_STEREO
    if cfg.images and set(cfg.images) != set(pair):
        raise ParameterError(
            f"images: give the rig's stereo pair {pair[0]} and {pair[1]} (got {', '.join(sorted(cfg.images))})"
        )
    bad = sorted(set(cfg.lidars) - set(rig.lidars))
    if bad:
        raise ParameterError(
            f"lidars: {', '.join(bad)} not in rig '{rig.name}' (its LiDARs: {', '.join(sorted(rig.lidars)) or 'none'})"
        )
    if (cfg.images or cfg.lidars) and not cfg.joints_topic:
        raise ParameterError(
            "images and scans need the joint readings: give the JointState topic (joints.topic)"
        )
    return pair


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
    got: Collected, cfg: IngestConfig, dropped: dict, warnings: list, pair: tuple[str, str]
) -> tuple[np.ndarray, tuple]:
    if not got.images:
        return np.zeros(0, np.int64), ()
    left, right = got.images[pair[0]], got.images[pair[1]]
    m = match_stereo(left.stamps_ns, right.stamps_ns, int(round(cfg.stereo_tolerance_s * 1e9)))
    for side, k in ((pair[0], m.unmatched_left), (pair[1], m.unmatched_right)):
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


def _drop(dropped: dict, reason: str, mask: np.ndarray, warnings: list, gap_s: float | None) -> None:
    k = int(np.count_nonzero(mask))
    if k:
        dropped[reason] = dropped.get(reason, 0) + k
        why = "" if gap_s is None else f" (no reading within {gap_s:g} s on both sides)"
        msg = f"{k} {reason}{why}; left out"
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
