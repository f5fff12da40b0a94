"""One pass over a recording: images and scans decoded into a staging folder, the small streams kept as arrays.

Reading once, in receive order, keeps memory to the small streams (joints, fixes, headings, odometry)
whatever the recording's size; which images and scans are kept is decided afterwards, from the stamps.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputDataError
from ..io.pcd import write_pcd
from .bag import Recording
from .config import ROLES, IngestConfig
from .messages import (
    CLOUD_TYPES,
    FIX_TYPES,
    IMAGE_TYPES,
    IMU_TYPES,
    JOINT_TYPES,
    ODOMETRY_TYPES,
    decode_cloud,
    decode_image,
    grey_png,
    header_stamp_ns,
    imu_yaw,
    joint_positions,
    navsat_fix,
    odometry_twist,
)
from .sync import check_increasing

log = logging.getLogger(__name__)


@dataclass
class _Stamps:
    """Header stamps and receive times of one topic, as they arrive."""

    topic: str
    header_ns: list[int] = field(default_factory=list)
    log_ns: list[int] = field(default_factory=list)

    def add(self, msg, t_log: int) -> None:
        self.header_ns.append(header_stamp_ns(msg))
        self.log_ns.append(t_log)

    def stamps(self, warnings: list[str]) -> np.ndarray:
        """Header stamps; receive times when the stream has none (with a warning); checked to increase."""
        h = np.asarray(self.header_ns, dtype=np.int64)
        unset = h == 0
        if unset.all() and h.size:
            msg = f"topic {self.topic}: messages carry no header stamp; using the recorder's receive times"
            log.warning(msg)
            warnings.append(msg)
            h = np.asarray(self.log_ns, dtype=np.int64)
        elif unset.any():
            raise InputDataError(
                f"topic {self.topic}: {int(unset.sum())} of {h.size} messages have no header stamp (0), "
                f"the first at message {int(np.flatnonzero(unset)[0]) + 1}"
            )
        check_increasing(h, self.topic)
        return h


@dataclass(frozen=True)
class Staged:
    """A stream of images or scans written to the staging folder."""

    topic: str
    stamps_ns: np.ndarray
    """``(N,)`` ns since the epoch."""
    files: tuple[Path, ...]


@dataclass(frozen=True)
class Series:
    """A stream of small readings kept in memory."""

    topic: str
    stamps_ns: np.ndarray
    """``(N,)`` ns since the epoch."""
    values: dict[str, np.ndarray]
    """Named arrays with N rows."""


@dataclass(frozen=True)
class Collected:
    """Everything read from the recording."""

    images: dict[str, Staged]
    clouds: dict[str, Staged]
    joints: Series | None
    """``positions_rad`` ``(N, 4)`` in ROLES order."""
    fixes: Series | None
    """``lat_deg lon_deg height_m status`` ``(N,)``, ``cov_enu_m2`` ``(N, 3, 3)``."""
    headings: Series | None
    """``yaw_enu_rad var_rad2`` ``(N,)``."""
    odometry: Series | None
    """``speed_mps yaw_rate_rad_s`` ``(N,)``."""
    messages: int
    """Messages read."""
    start_ns: int
    """The recording's first message (receive time), ns since the epoch."""
    warnings: tuple[str, ...]


def collect(
    rec: Recording,
    cfg: IngestConfig,
    staging: Path,
    image_size: dict[str, tuple[int, int]],
) -> Collected:
    """Read the mapped topics of ``rec`` once; images and scans go to ``staging`` as PNG and PCD files.

    ``image_size`` gives the (width, height) each camera must have (the rig's resolution).
    """
    what: dict[str, tuple[str, str]] = {}  # topic -> (kind, name)
    labels: dict[str, str] = {}
    conns = []

    def want(topic: str | None, types: tuple[str, ...], kind: str, name: str) -> None:
        if topic is None:
            return
        label = f"{'image' if kind == 'image' else 'lidar'} {name}" if kind in ("image", "cloud") else name
        if topic in what:
            raise InputDataError(f"topic {topic} is mapped twice ({labels[topic]} and {label})")
        conns.extend(rec.connections(topic, types, label))
        what[topic] = (kind, name)
        labels[topic] = label

    for name, topic in cfg.images.items():
        want(topic, IMAGE_TYPES, "image", name)
    for name, topic in cfg.lidars.items():
        want(topic, CLOUD_TYPES, "cloud", name)
    want(cfg.joints_topic, JOINT_TYPES, "joints", "joints")
    want(cfg.gnss_topic, FIX_TYPES, "fix", "gnss")
    want(cfg.heading_topic, IMU_TYPES, "heading", "heading")
    want(cfg.odometry_topic, ODOMETRY_TYPES, "odometry", "odometry")

    start = rec.start_ns
    start_ns = None if cfg.start_s is None else start + int(round(cfg.start_s * 1e9))
    stop_ns = None if cfg.end_s is None else start + int(round(cfg.end_s * 1e9))
    stamps = {t: _Stamps(t) for t in what}
    files: dict[str, list[Path]] = {t: [] for t in what}
    size: dict[str, tuple[int, int]] = {}
    rows: dict[str, list] = {t: [] for t in what}
    joint_names = tuple(cfg.roles[r].name for r in ROLES) if cfg.joints_topic else ()
    for d in {n for k, n in what.values() if k in ("image", "cloud")}:
        (staging / d).mkdir(parents=True, exist_ok=True)
    n = 0
    for topic, t_log, msg in rec.messages(conns, start_ns, stop_ns, description="reading recording"):
        kind, name = what[topic]
        k = len(stamps[topic].log_ns)
        if kind == "image":
            fast = grey_png(msg)
            if fast is not None:
                img, png, hw = None, fast[2], (fast[0], fast[1])
            else:
                img, png = decode_image(msg, topic)
                hw = (img.shape[1], img.shape[0])
            first = size.setdefault(topic, hw)
            if hw != first:
                raise InputDataError(
                    f"topic {topic}: images of varying size ({hw[0]}x{hw[1]} at message {k + 1}, {first[0]}x{first[1]} before)"
                )
            want_size = image_size.get(name)
            if want_size is not None and hw != tuple(want_size):
                raise InputDataError(
                    f"topic {topic}: images are {hw[0]}x{hw[1]} but the rig's camera {name} is "
                    f"{want_size[0]}x{want_size[1]} (give the rig of this camera)"
                )
            f = staging / name / f"{k:08d}.png"
            if png is not None:
                f.write_bytes(png)
            elif not cv2.imwrite(str(f), img):
                raise InputDataError(f"cannot write {f}")
            files[topic].append(f)
        elif kind == "cloud":
            cols = decode_cloud(msg, topic)
            f = staging / name / f"{k:08d}.pcd"
            write_pcd(f, cols)
            files[topic].append(f)
        elif kind == "joints":
            rows[topic].append(joint_positions(msg, joint_names, topic))
        elif kind == "fix":
            rows[topic].append(navsat_fix(msg))
        elif kind == "heading":
            rows[topic].append(imu_yaw(msg, topic))
        else:
            rows[topic].append(odometry_twist(msg))
        stamps[topic].add(msg, t_log)
        n += 1

    warnings: list[str] = []
    t_of = {t: s.stamps(warnings) for t, s in stamps.items()}

    def staged(kind: str) -> dict[str, Staged]:
        return {nm: Staged(t, t_of[t], tuple(files[t])) for t, (k, nm) in what.items() if k == kind}

    def series(kind: str, make) -> Series | None:
        t = next((t for t, (k, _) in what.items() if k == kind), None)
        if t is None:
            return None
        return Series(t, t_of[t], make(rows[t]))

    return Collected(
        images=staged("image"),
        clouds=staged("cloud"),
        joints=series("joints", lambda r: {"positions_rad": np.asarray(r, float).reshape(-1, 4)}),
        fixes=series("fix", _fix_values),
        headings=series(
            "heading",
            lambda r: {
                "yaw_enu_rad": np.asarray([x[0] for x in r], float),
                "var_rad2": np.asarray([x[1] for x in r], float),
            },
        ),
        odometry=series(
            "odometry",
            lambda r: {
                "speed_mps": np.asarray([x[0] for x in r], float),
                "yaw_rate_rad_s": np.asarray([x[1] for x in r], float),
            },
        ),
        messages=n,
        start_ns=start,
        warnings=tuple(warnings),
    )


def _fix_values(r: list) -> dict[str, np.ndarray]:
    return {
        "lat_deg": np.asarray([x[0] for x in r], float),
        "lon_deg": np.asarray([x[1] for x in r], float),
        "height_m": np.asarray([x[2] for x in r], float),
        "status": np.asarray([x[3] for x in r], np.int64),
        "cov_enu_m2": np.asarray([x[4] for x in r], float).reshape(-1, 3, 3),
    }
