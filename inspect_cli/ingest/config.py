"""What to read from a recording and how: the ingest configuration (YAML keys of docs/formats.md).

A config file and the command's options give the same keys; ``config_from`` merges them (the options
win) and validates once, so every ingest, from the CLI or from Python, goes through one set of checks.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ..errors import ParameterError, SchemaError
from ..site import parse_roi_vehicle

ROLES = ("swing", "boom", "stick", "bucket")
"""The joints of frames.csv, in kinematic order (each relative to the previous link)."""


@dataclass(frozen=True)
class RoleConfig:
    """How one JointState joint becomes one frames.csv reading."""

    name: str
    """Joint name in the JointState message."""
    sign: float = 1.0
    """+1 or -1: multiplies the position before the offset (a joint turning the other way)."""
    offset_deg: float = 0.0
    """Added after the sign: reading_deg = sign * degrees(position) + offset_deg."""
    absolute: bool = False
    """True when the reading is the link's own pitch (a machine-control IMU on the link), False when it
    is relative to the previous link (frames.csv's convention); absolute readings are made relative."""


@dataclass(frozen=True)
class StationConfig:
    """How a recording is cut into stationary sweeps (ingest/stations.py)."""

    window_s: float = 10.0
    """Length of the sliding window in which the swing axis is fitted."""
    min_duration_s: float = 20.0
    """Shortest stationary stretch kept as a sweep."""
    tolerance_m: float = 0.05
    """Floor of the fit residual (RMS, m) below which the swing axis counts as still."""
    max_antenna_radius_m: float = 6.0
    """Largest plausible distance of the GNSS antenna from the swing axis; a fit needing more is driving."""
    speed_mps: float = 0.05
    """Odometry speed above which the tracks are driving."""
    yaw_rate_deg_s: float = 1.0
    """Odometry yaw rate above which the tracks are turning."""
    swing_sigma_deg: float = 2.0
    """Error of one swing reading (the paper's encoder: 2 deg), when the swing, not a GNSS heading, turns the arc."""


@dataclass(frozen=True)
class IngestConfig:
    """Topic mapping and time handling of one ingest (docs/formats.md, "Ingest configuration")."""

    images: Mapping[str, str] = field(default_factory=dict)
    """Camera name -> Image or CompressedImage topic: the rig's stereo pair (``left``, ``right`` by default)."""
    lidars: Mapping[str, str] = field(default_factory=dict)
    """LiDAR name (as the rig names it, e.g. ``lidar_boom``) -> PointCloud2 topic."""
    joints_topic: str | None = None
    """JointState topic (positions in radians, REP 103)."""
    roles: Mapping[str, RoleConfig] = field(default_factory=dict)
    """swing, boom, stick, bucket -> the joint that gives it (default: the joint named like the role)."""
    gnss_topic: str | None = None
    """NavSatFix topic."""
    heading_topic: str | None = None
    """Imu topic whose orientation gives the heading (ENU yaw, REP 103)."""
    odometry_topic: str | None = None
    """Odometry topic of the tracks (nav_msgs/Odometry twist), for telling driving from swinging."""
    crs: str | None = None
    """Projected CRS of the outputs (``EPSG:xxxx``); needed with a GNSS topic."""
    geoid_separation_m: float | None = None
    """N of the site: heights become orthometric (ellipsoidal - N); None keeps them ellipsoidal."""
    roi_vehicle_m: tuple[float, float, float, float] | None = None
    """Region to inspect (xmin, xmax, ymin, ymax), vehicle frame, m; written to site.yaml."""
    design: Path | None = None
    """Design file copied to design/."""
    stereo_tolerance_s: float = 0.005
    """Largest left-right header stamp difference of one stereo pair."""
    max_joint_gap_s: float = 0.2
    """Longest gap between joint readings across which a frame or scan is still interpolated."""
    max_gnss_gap_s: float = 1.0
    """Longest gap between GNSS fixes (and headings) across which a frame is still placed."""
    start_s: float | None = None
    """Keep only messages at or after this time, s since the recording's first message."""
    end_s: float | None = None
    """Keep only messages before this time, s since the recording's first message."""
    stations: StationConfig = StationConfig()
    """Sweep and station segmentation."""

    def topics(self) -> dict[str, str]:
        """Every topic read, keyed by what it is for (``image left``, ``joints``, ...)."""
        t = {f"image {k}": v for k, v in self.images.items()}
        t |= {f"lidar {k}": v for k, v in self.lidars.items()}
        for what, topic in (
            ("joints", self.joints_topic),
            ("gnss", self.gnss_topic),
            ("heading", self.heading_topic),
            ("odometry", self.odometry_topic),
        ):
            if topic:
                t[what] = topic
        return t


def load_config_file(path: str | os.PathLike) -> dict:
    """Read an ingest config YAML into a mapping; relative paths in it are made relative to its folder."""
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"ingest config not found: {path}")
    try:
        d = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise SchemaError(f"{path}: not valid YAML ({err})") from err
    if d is None:
        d = {}
    if not isinstance(d, dict):
        raise SchemaError(f"{path}: expected a mapping of ingest keys (docs/formats.md)")
    if isinstance(d.get("design"), str) and not Path(d["design"]).is_absolute():
        d["design"] = str(path.parent / d["design"])
    return d


def merge(base: Mapping, override: Mapping) -> dict:
    """Nested merge of two key mappings: ``override``'s values win, mappings are merged key by key."""
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


_TOP = {
    "images",
    "lidars",
    "joints",
    "gnss",
    "odometry",
    "crs",
    "roi_vehicle_m",
    "design",
    "time",
    "stations",
}


def config_from(d: Mapping, where: str = "ingest config") -> IngestConfig:
    """Validate a mapping of ingest keys (docs/formats.md) into an IngestConfig; errors name the key."""
    unknown = set(d) - _TOP
    if unknown:
        raise SchemaError(
            f"{where}: unknown key(s) {', '.join(sorted(unknown))} (known: {', '.join(sorted(_TOP))})"
        )
    images = _topic_map(d.get("images"), f"{where}: images")
    lidars = _topic_map(d.get("lidars"), f"{where}: lidars")
    j = d.get("joints") or {}
    if isinstance(j, str):
        j = {"topic": j}
    if not isinstance(j, Mapping):
        raise SchemaError(f"{where}: joints must be a mapping (topic, swing, boom, stick, bucket)")
    bad = set(j) - {"topic", *ROLES}
    if bad:
        raise SchemaError(f"{where}: joints: unknown key(s) {', '.join(sorted(bad))}")
    roles = {r: _role(j.get(r), r, f"{where}: joints.{r}") for r in ROLES}
    g = d.get("gnss") or {}
    if isinstance(g, str):
        g = {"topic": g}
    if not isinstance(g, Mapping) or set(g) - {"topic", "heading", "geoid_separation_m"}:
        raise SchemaError(f"{where}: gnss must be a mapping with topic, heading, geoid_separation_m")
    odom = d.get("odometry")
    if isinstance(odom, Mapping):
        odom = odom.get("topic")
    t = d.get("time") or {}
    if not isinstance(t, Mapping):
        raise SchemaError(f"{where}: time must be a mapping")
    tkeys = {"stereo_tolerance_s", "max_joint_gap_s", "max_gnss_gap_s", "start_s", "end_s"}
    if set(t) - tkeys:
        raise SchemaError(f"{where}: time: unknown key(s) {', '.join(sorted(set(t) - tkeys))}")
    s = d.get("stations") or {}
    skeys = set(StationConfig.__dataclass_fields__)
    if not isinstance(s, Mapping) or set(s) - skeys:
        raise SchemaError(f"{where}: stations: known keys are {', '.join(sorted(skeys))}")
    stations = StationConfig(**{k: _positive(v, f"{where}: stations.{k}") for k, v in s.items()})
    cfg = IngestConfig(
        images=images,
        lidars=lidars,
        joints_topic=_topic(j.get("topic"), f"{where}: joints.topic"),
        roles=roles,
        gnss_topic=_topic(g.get("topic"), f"{where}: gnss.topic"),
        heading_topic=_topic(g.get("heading"), f"{where}: gnss.heading"),
        odometry_topic=_topic(odom, f"{where}: odometry"),
        crs=None if d.get("crs") is None else str(d["crs"]),
        geoid_separation_m=_finite(g.get("geoid_separation_m"), f"{where}: gnss.geoid_separation_m"),
        roi_vehicle_m=parse_roi_vehicle(d.get("roi_vehicle_m"), f"{where}: roi_vehicle_m"),
        design=None if d.get("design") is None else Path(d["design"]),
        stereo_tolerance_s=_positive(t.get("stereo_tolerance_s", 0.005), f"{where}: time.stereo_tolerance_s"),
        max_joint_gap_s=_positive(t.get("max_joint_gap_s", 0.2), f"{where}: time.max_joint_gap_s"),
        max_gnss_gap_s=_positive(t.get("max_gnss_gap_s", 1.0), f"{where}: time.max_gnss_gap_s"),
        start_s=_finite(t.get("start_s"), f"{where}: time.start_s"),
        end_s=_finite(t.get("end_s"), f"{where}: time.end_s"),
        stations=stations,
    )
    if cfg.start_s is not None and cfg.end_s is not None and cfg.end_s <= cfg.start_s:
        raise ParameterError(f"{where}: time.end_s ({cfg.end_s}) must be after time.start_s ({cfg.start_s})")
    if (cfg.gnss_topic or cfg.heading_topic) and not cfg.crs:
        raise ParameterError(f"{where}: a GNSS topic needs the site CRS (crs: EPSG:...)")
    if cfg.heading_topic and not cfg.gnss_topic:
        raise ParameterError(
            f"{where}: gnss.heading needs gnss.topic (the heading is written beside the fixes)"
        )
    return cfg


def _topic(v, what: str) -> str | None:
    if v is None:
        return None
    if not isinstance(v, str) or not v.strip():
        raise SchemaError(f"{what}: expected a topic name, got {v!r}")
    return v.strip()


def _topic_map(v, what: str) -> dict[str, str]:
    if v is None:
        return {}
    if not isinstance(v, Mapping):
        raise SchemaError(f"{what}: expected a mapping NAME: TOPIC, got {v!r}")
    return {str(k): _topic(t, f"{what}.{k}") for k, t in v.items()}  # type: ignore[misc]


def _role(v, role: str, what: str) -> RoleConfig:
    if v is None:
        return RoleConfig(name=role)
    if isinstance(v, str):
        return RoleConfig(name=v)
    if not isinstance(v, Mapping) or set(v) - {"name", "sign", "offset_deg", "absolute"}:
        raise SchemaError(f"{what}: expected a joint name or a mapping with name, sign, offset_deg, absolute")
    sign = v.get("sign", 1)
    if isinstance(sign, bool) or sign not in (1, -1):
        raise SchemaError(f"{what}.sign: must be 1 or -1, got {sign!r}")
    absolute = v.get("absolute", False)
    if not isinstance(absolute, bool):
        raise SchemaError(f"{what}.absolute: must be true or false, got {absolute!r}")
    if absolute and role == "swing":
        raise SchemaError(f"{what}.absolute: the swing has no previous link to be relative to")
    return RoleConfig(
        name=str(v.get("name", role)),
        sign=float(sign),
        offset_deg=_finite(v.get("offset_deg", 0.0), f"{what}.offset_deg") or 0.0,
        absolute=absolute,
    )


def _finite(v, what: str) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool):
        raise SchemaError(f"{what}: expected a number, got {v!r}")
    try:
        x = float(v)
    except (TypeError, ValueError) as err:
        raise SchemaError(f"{what}: expected a number, got {v!r}") from err
    if not math.isfinite(x):
        raise SchemaError(f"{what}: must be finite, got {v!r}")
    return x


def _positive(v, what: str) -> float:
    x = _finite(v, what)
    if x is None or x <= 0:
        raise ParameterError(f"{what}: must be a positive number, got {v!r}")
    return x
