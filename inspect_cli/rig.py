"""The rig: cameras, LiDARs, GNSS antennas, joint sensors, transforms to the excavator's links, the boom joint.

Stored as one plain YAML file (``rig.yaml``, see docs/formats.md). Transforms follow ``T_a_b``
(``p_a = T_a_b @ p_b``). Frames: ``vehicle``, ``cabin``, ``boom``, ``stick``, ``bucket`` (links) and one
frame per sensor, named as the sensor (cameras: OpenCV frames; LiDARs: z = spin axis). Schema version 2
names every sensor freely and says which link it rides on; version 1 (exactly ``left``, ``right``,
``lidar_boom``, ``lidar_cabin``) is converted on load.
"""

from __future__ import annotations

import logging
import math
import os
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

from .camera import Camera
from .errors import InputDataError, RigError, SchemaError

log = logging.getLogger(__name__)

SCHEMA_VERSION = 2
"""The version :func:`save_rig` writes."""
READ_VERSIONS = (1, 2)
"""The versions :func:`load_rig` reads (1 is converted on load)."""
REQUIRED_TRANSFORMS = ("T_boom_left", "T_right_left", "T_boom_lidar_boom", "T_cabin_lidar_cabin")
"""The transforms of a version-1 rig (its fixed sensors' placement)."""
LINKS = ("cabin", "boom", "stick", "bucket")
"""The excavator's links a sensor can ride on."""
JOINTS = ("swing", "boom", "stick", "bucket")
"""The joints a joint sensor reads, in the order of a frame's readings (joints.csv)."""
DEFAULT_JOINT_SIGMAS_DEG = (2.0, 0.1, 0.1, 0.1)
"""1-sigma per reading of the swing, boom, stick and bucket sensors when the rig declares none (the
paper: swing encoder 2 deg, boom IMU 0.1 deg)."""
V1_LINKS = {"left": "boom", "right": "boom", "lidar_boom": "boom", "lidar_cabin": "cabin", "gnss": "cabin"}
"""The links of a version-1 rig's fixed sensors."""
V1_STEREO = ("left", "right")
"""A version-1 rig's stereo pair (reference, other): the default pair where no rig names one (c2c without a
rig, a rig with cameras ``left`` and ``right`` and no ``stereo``, the capture and ingest defaults)."""
V1_SWEEP_LIDARS = ("lidar_boom", "lidar_cabin")
"""A version-1 rig's boom and cabin LiDARs: the default names where no rig is at hand."""


@dataclass(frozen=True)
class Transform:
    """A calibrated rigid transform with its uncertainty."""

    name: str
    """``T_parent_child``."""
    matrix: np.ndarray = field(compare=False)
    """4x4, maps points in ``child`` to ``parent``."""
    covariance: np.ndarray | None = field(default=None, compare=False)
    """6x6 covariance of the left perturbation [rotation vector (rad), translation (m)], or None."""
    rms: float | None = None
    """Residual RMS of the fit that produced it (unit in ``rms_unit``)."""
    rms_unit: str | None = None
    source: str = "nominal"
    """``nominal`` (CAD), ``truth`` (simulator) or the calibration step (``c2c``, ``l2c``, ``l2l``, ``s2v``)."""
    frames: tuple[str, str] | None = None
    """``(parent, child)``; None: parsed from ``name`` with the frames of the rig it is put in."""

    @property
    def parent(self) -> str:
        return (self.frames or split_name(self.name))[0]

    @property
    def child(self) -> str:
        return (self.frames or split_name(self.name))[1]

    def sigma(self) -> tuple[float, float] | None:
        """1-sigma rotation (deg) and translation (m) magnitudes from the covariance."""
        if self.covariance is None:
            return None
        c = np.asarray(self.covariance)
        return math.degrees(math.sqrt(np.trace(c[:3, :3]))), math.sqrt(np.trace(c[3:, 3:]))


def transform_name(parent: str, child: str) -> str:
    """``T_<parent>_<child>``."""
    return f"T_{parent}_{child}"


def split_name(name: str, frames: set[str] | frozenset[str] | None = None) -> tuple[str, str]:
    """Parent and child frame of ``T_parent_child`` among ``frames`` (default: a version-1 rig's frames).

    Frame names may hold underscores (``lidar_boom``), so the split needs the frames that exist; a name
    that splits two ways is refused (a version-2 rig.yaml gives ``parent`` and ``child`` instead).
    """
    frames = FRAMES if frames is None else frames
    if not name.startswith("T_"):
        raise SchemaError(f"transform name '{name}' must be T_<parent>_<child>")
    rest = name[2:]
    found = [
        (f, rest[len(f) + 1 :]) for f in frames if rest.startswith(f + "_") and rest[len(f) + 1 :] in frames
    ]
    if len(found) == 1:
        return found[0]
    if found:
        raise SchemaError(f"transform name '{name}' splits into frames in more than one way: {sorted(found)}")
    raise SchemaError(f"transform name '{name}': frames must be two of {sorted(frames)}")


FRAMES = {
    "vehicle",
    "cabin",
    "boom",
    "stick",
    "bucket",
    "left",
    "right",
    "lidar_boom",
    "lidar_cabin",
    "imu_boom",
    "gnss",
    "site",
}


@dataclass(frozen=True)
class Lidar:
    """A spinning multi-beam LiDAR."""

    name: str
    beams: int = 64
    """Number of laser beams (rings)."""
    vertical_fov_deg: tuple[float, float] = (-22.5, 22.5)
    """Lowest and highest beam elevation, about the sensor's x-y plane."""
    azimuth_samples: int = 1024
    """Returns per beam per revolution."""
    rate_hz: float = 10.0
    """Revolutions per second."""
    range_sigma_m: float = 0.03
    """1-sigma range noise (the v of equation (2) is its square)."""
    range_offset_m: float = 0.0
    """Constant added to every range by the sensor (estimated by l2c when asked)."""
    max_range_m: float = 60.0


@dataclass(frozen=True)
class GnssAntenna:
    """A GNSS antenna (the primary one of a dual-antenna receiver: its frame has x along the baseline)."""

    name: str
    horizontal_sigma_m: float | None = None
    """1-sigma of a fix's easting and northing; None: each fix's stated sigma (gnss.csv) is used."""
    vertical_sigma_m: float | None = None
    """1-sigma of a fix's height; None: each fix's stated sigma."""
    heading_sigma_deg: float | None = None
    """1-sigma of the dual-antenna heading; None: each fix's stated sigma (or no heading)."""


@dataclass(frozen=True)
class JointSensor:
    """A sensor that reads one joint angle (the swing encoder, the boom / stick / bucket IMUs)."""

    name: str
    joint: str
    """The joint it reads: one of :data:`JOINTS`."""
    sigma_deg: float
    """1-sigma error of one reading."""
    kind: str = "imu"
    """``encoder`` or ``imu`` (informative)."""


DEFAULT_JOINT_SENSORS = (
    JointSensor("swing_encoder", "swing", DEFAULT_JOINT_SIGMAS_DEG[0], "encoder"),
    JointSensor("boom_imu", "boom", DEFAULT_JOINT_SIGMAS_DEG[1], "imu"),
    JointSensor("stick_imu", "stick", DEFAULT_JOINT_SIGMAS_DEG[2], "imu"),
    JointSensor("bucket_imu", "bucket", DEFAULT_JOINT_SIGMAS_DEG[3], "imu"),
)
"""The joint sensors of a rig that declares none (version 1): today's reading sigmas."""
DEFAULT_JOINT_SENSOR_LINKS = {
    "swing_encoder": "cabin",
    "boom_imu": "boom",
    "stick_imu": "stick",
    "bucket_imu": "bucket",
}


@dataclass(frozen=True)
class BoomJoint:
    """The boom's revolute joint in the cabin frame and how the boom IMU reads it."""

    axis_point_cabin_m: tuple[float, float, float]
    """A point on the boom rotation axis, cabin frame."""
    axis_direction_cabin: tuple[float, float, float]
    """Unit direction of the axis; a positive boom angle rotates about it (right hand) and raises the boom."""
    imu_offset_deg: float = 0.0
    """True boom angle = IMU reading + offset."""
    covariance: np.ndarray | None = field(default=None, compare=False)
    source: str = "nominal"


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in a link frame, used to reject the excavator's own body from LiDAR scans."""

    frame: str
    center_m: tuple[float, float, float]
    half_extent_m: tuple[float, float, float]


@dataclass(frozen=True)
class Arm:
    """Link lengths of the planar arm chain: boom -> stick -> bucket, joints parallel to the boom axis."""

    boom_length_m: float = 5.7
    stick_length_m: float = 2.9
    bucket_length_m: float = 1.4
    swing_offset_deg: float = 0.0
    """True swing angle = encoder reading + offset."""
    body_boxes: tuple[Box, ...] = ()


@dataclass(frozen=True)
class Rig:
    """Every sensor of a machine, where it sits on which link, and the arm's kinematic parameters."""

    cameras: dict[str, Camera]
    """Cameras by name."""
    transforms: dict[str, Transform]
    """Transforms by name ``T_<parent>_<child>``: each sensor's to its link (directly or through other
    sensors, e.g. ``T_right_left`` then ``T_boom_left``) and what calibration estimated between sensors."""
    boom_joint: BoomJoint
    lidars: dict[str, Lidar] = field(default_factory=dict)
    """LiDARs by name."""
    arm: Arm = field(default_factory=Arm)
    name: str = "rig"
    notes: str = ""
    gnss: dict[str, GnssAntenna] = field(default_factory=dict)
    """GNSS antennas by name; a frame ``gnss`` in ``transforms`` (version 1) is an antenna of that name."""
    joint_sensors: dict[str, JointSensor] = field(default_factory=dict)
    """Joint sensors by name; none given: :data:`DEFAULT_JOINT_SENSORS`."""
    stereo: tuple[str, str] | None = None
    """The stereo pair's (reference, other) camera; None: ``(left, right)`` when the rig has both."""
    links: dict[str, str] = field(default_factory=dict)
    """Sensor name -> the link it rides on (one of :data:`LINKS`); a sensor not listed gets the link its
    transforms lead to."""
    source: str = field(default="", compare=False)
    """The file it was read from ('' when built in code), for messages."""

    def __post_init__(self) -> None:
        # Derived here so that a rig built in code, read from version 1 or from version 2 holds the same.
        frames = self.frame_names()
        trs = {
            n: t if t.frames is not None else replace(t, frames=split_name(n, frames))
            for n, t in self.transforms.items()
        }
        object.__setattr__(self, "transforms", trs)
        if not self.gnss and any("gnss" in t.frames for t in trs.values()):
            object.__setattr__(self, "gnss", {"gnss": GnssAntenna("gnss")})
        if not self.joint_sensors:
            object.__setattr__(self, "joint_sensors", {j.name: j for j in DEFAULT_JOINT_SENSORS})
        if self.stereo is None and set(V1_STEREO) <= set(self.cameras):
            object.__setattr__(self, "stereo", V1_STEREO)
        elif self.stereo is not None:
            object.__setattr__(self, "stereo", tuple(self.stereo))
        links = dict(self.links)
        for s in [*self.cameras, *self.lidars, *self.gnss, *self.joint_sensors]:
            if s not in links:
                found = self._nearest_link(s)
                if found is None:
                    found = V1_LINKS.get(s) or DEFAULT_JOINT_SENSOR_LINKS.get(s)
                if found is not None:
                    links[s] = found
        object.__setattr__(self, "links", links)

    # -- frames and transforms ------------------------------------------------------------------------

    def sensor_names(self) -> list[str]:
        """Every sensor's name: cameras, LiDARs, GNSS antennas, joint sensors."""
        return [*self.cameras, *self.lidars, *self.gnss, *self.joint_sensors]

    def frame_names(self) -> frozenset[str]:
        """Frames a transform may name: the links, ``vehicle``, ``site``, the sensors, version 1's frames."""
        return frozenset(FRAMES) | set(LINKS) | set(self.sensor_names())

    def _edges(self, frame: str):
        for t in self.transforms.values():
            p, c = t.frames or split_name(t.name)
            if p == frame:
                yield c, t, False
            elif c == frame:
                yield p, t, True

    def _path(self, a: str, b: str) -> list[tuple[Transform, bool]] | None:
        """Transforms leading from frame ``a`` to ``b`` (breadth first), each with whether it is inverted."""
        prev: dict[str, tuple[str, Transform, bool] | None] = {a: None}
        todo = deque([a])
        while todo:
            f = todo.popleft()
            if f == b:
                out = []
                while prev[f] is not None:
                    g, t, inv = prev[f]
                    out.append((t, inv))
                    f = g
                return out[::-1]
            for g, t, inv in self._edges(f):
                if g not in prev:
                    prev[g] = (f, t, inv)
                    todo.append(g)
        return None

    def _nearest_link(self, sensor: str) -> str | None:
        prev = {sensor}
        todo = deque([sensor])
        while todo:
            f = todo.popleft()
            if f in LINKS:
                return f
            for g, _, _ in self._edges(f):
                if g not in prev:
                    prev.add(g)
                    todo.append(g)
        return None

    def T(self, name: str) -> np.ndarray:
        """A transform by name; the inverse is found too (``T_left_boom`` from ``T_boom_left``)."""
        if name in self.transforms:
            return self.transforms[name].matrix
        for t in self.transforms.values():
            if transform_name(t.child, t.parent) == name:
                from .geometry import invert

                return invert(t.matrix)
        raise SchemaError(f"rig '{self.name}' has no transform {name} (nor its inverse)")

    def T_frames(self, parent: str, child: str) -> np.ndarray:
        """``T_parent_child`` composed along the rig's transforms (``T_boom_right = T_boom_left @ T_left_right``)."""
        if parent == child:
            return np.eye(4)
        path = self._path(parent, child)
        if path is None:
            raise SchemaError(
                f"rig '{self.name}'{self._where()}: no chain of transforms from '{parent}' to '{child}'"
            )
        from .geometry import invert

        M = None
        for t, inv in path:
            step = invert(t.matrix) if inv else t.matrix
            M = step if M is None else M @ step
        return M

    def link_of(self, sensor: str) -> str:
        """The link (``cabin``, ``boom``, ...) a sensor rides on."""
        if sensor not in self.links:
            raise SchemaError(f"rig '{self.name}'{self._where()}: sensor '{sensor}' is on no link")
        return self.links[sensor]

    def T_link_sensor(self, sensor: str) -> np.ndarray:
        """``T_<link>_<sensor>``: the sensor's place on its link (see :meth:`link_of`)."""
        return self.T_frames(self.link_of(sensor), sensor)

    # -- sensors --------------------------------------------------------------------------------------

    def camera(self, name: str) -> Camera:
        if name not in self.cameras:
            raise SchemaError(f"rig '{self.name}' has no camera '{name}' (has: {sorted(self.cameras)})")
        return self.cameras[name]

    def lidar(self, name: str) -> Lidar:
        """The LiDAR ``name``."""
        if name not in self.lidars:
            raise SchemaError(f"rig '{self.name}' has no LiDAR '{name}' (has: {sorted(self.lidars)})")
        return self.lidars[name]

    @property
    def stereo_pair(self) -> tuple[str, str] | None:
        """Names of the stereo pair's reference and second camera, or None (none declared, or one is missing)."""
        if self.stereo is None or not set(self.stereo) <= set(self.cameras):
            return None
        return self.stereo

    @property
    def joint_sigmas_deg(self) -> tuple[float, float, float, float]:
        """1-sigma per reading of the swing, boom, stick, bucket sensors (a joint without one: the default)."""
        by_joint: dict[str, float] = {}
        for j in self.joint_sensors.values():
            by_joint.setdefault(j.joint, j.sigma_deg)
        return tuple(float(by_joint.get(j, d)) for j, d in zip(JOINTS, DEFAULT_JOINT_SIGMAS_DEG, strict=True))

    def needs(
        self,
        stage: str,
        *,
        cameras: int = 0,
        lidars: int = 0,
        stereo: bool = False,
        sensors: tuple[str, ...] = (),
    ) -> None:
        """Check the rig has the sensors a stage uses, else say which ones it needs.

        Parameters
        ----------
        stage : str
            The stage's name for the message (``prior``, ``survey``, ``c2c``, ...).
        cameras, lidars : int
            How many cameras / LiDARs the stage needs at least.
        stereo : bool
            The stage needs a stereo pair (``stereo`` in rig.yaml, or cameras ``left`` and ``right``).
        sensors : tuple of str
            Sensors the stage names (cameras or LiDARs), each of which must be in the rig.

        Raises
        ------
        RigError
            Naming the rig (and its file) and what is missing.
        """
        want, ok = [], True
        if cameras:
            want.append(_count(cameras, "camera"))
            ok &= len(self.cameras) >= cameras
        if lidars:
            want.append(_count(lidars, "LiDAR"))
            ok &= len(self.lidars) >= lidars
        if stereo:
            want.append("a stereo pair (rig.yaml's stereo: [reference, other], or cameras left and right)")
            ok &= self.stereo_pair is not None
        known = {*self.cameras, *self.lidars, *self.gnss, *self.joint_sensors}
        sensors = tuple(dict.fromkeys(sensors))
        if sensors:
            want.append(f"the sensors {', '.join(sensors)}")
            ok &= set(sensors) <= known
        if ok:
            return
        have = f"cameras: {_names(self.cameras)}; LiDARs: {_names(self.lidars)}"
        gone = [s for s in (*sensors, *(self.stereo or ())) if s not in known]
        if gone:
            have += f"; no {', '.join(dict.fromkeys(gone))}"
        raise RigError(f"{stage} needs {' and '.join(want)}: rig '{self.name}'{self._where()} has {have}")

    def stereo_as_left_right(self) -> Rig:
        """The rig with its stereo pair named ``left`` (reference) and ``right``, as the survey's code names them.

        The same rig when the pair is already so named; otherwise the pair's cameras, frames,
        transforms and links are renamed (``T_cabin_cam_a`` becomes ``T_cabin_left``).
        """
        self.needs("survey", stereo=True)
        ref, other = self.stereo_pair
        if (ref, other) == V1_STEREO:
            return self
        rename = dict(zip((ref, other), V1_STEREO, strict=True))
        clash = [n for n in V1_STEREO if n in self.sensor_names() and n not in rename]
        if clash:
            raise RigError(
                f"rig '{self.name}'{self._where()}: the stereo pair is ({ref}, {other}) but another sensor is "
                f"named {', '.join(clash)}; the survey names the pair left and right"
            )

        return self.renamed(rename)

    def renamed(self, names: dict[str, str]) -> Rig:
        """The rig with sensors renamed (``names``: old -> new): their frames, transforms, links and the pair.

        Cameras, LiDARs and GNSS antennas may be renamed; a new name that another sensor already holds is
        refused.
        """
        known = {*self.cameras, *self.lidars, *self.gnss}
        unknown = sorted(set(names) - known)
        if unknown:
            raise RigError(f"rig '{self.name}'{self._where()}: no sensor {', '.join(unknown)} to rename")
        kept = [n for n in self.sensor_names() if n not in names]
        clash = sorted({*names.values()} & set(kept)) + sorted(
            n for n in set(names.values()) if list(names.values()).count(n) > 1
        )
        if clash:
            raise RigError(
                f"rig '{self.name}'{self._where()}: cannot rename to {', '.join(dict.fromkeys(clash))}: "
                "another sensor holds that name"
            )

        def r(n: str) -> str:
            return names.get(n, n)

        trs = {}
        for t in self.transforms.values():
            p, c = r(t.parent), r(t.child)
            trs[transform_name(p, c)] = replace(t, name=transform_name(p, c), frames=(p, c))
        return replace(
            self,
            cameras={r(n): replace(c, name=r(n)) for n, c in self.cameras.items()},
            lidars={r(n): replace(v, name=r(n)) for n, v in self.lidars.items()},
            gnss={r(n): replace(v, name=r(n)) for n, v in self.gnss.items()},
            transforms=trs,
            stereo=None if self.stereo is None else (r(self.stereo[0]), r(self.stereo[1])),
            links={r(n): link for n, link in self.links.items()},
        )

    def lidar_on(self, link: str) -> str | None:
        """The (first) LiDAR riding on ``link`` (``boom``, ``cabin``), or None."""
        return next((n for n in self.lidars if self.links.get(n) == link), None)

    def sweep_lidars(self, stage: str) -> tuple[str, str]:
        """The boom sweep's (source, target) LiDARs: the one on the boom and the one on the cabin.

        l2l registers the source onto the target at every boom angle and s2v solves the boom joint from
        them; ``stage`` names the step in the message when the rig has no such pair.

        Raises
        ------
        RigError
            The rig has fewer than two LiDARs, or none on the boom or none on the cabin.
        """
        self.needs(stage, lidars=2)
        boom, cabin = self.lidar_on("boom"), self.lidar_on("cabin")
        if boom is None or cabin is None:
            on = ", ".join(f"{n} on the {self.links.get(n, 'no link')}" for n in self.lidars)
            raise RigError(
                f"{stage} needs a LiDAR on the boom and one on the cabin: rig '{self.name}'{self._where()} has {on}"
            )
        return boom, cabin

    def _where(self) -> str:
        return f" ({self.source})" if self.source else ""

    def with_transform(self, tr: Transform) -> Rig:
        return replace(self, transforms={**self.transforms, tr.name: tr})

    def with_camera(self, cam: Camera) -> Rig:
        return replace(self, cameras={**self.cameras, cam.name: cam})

    @property
    def baseline_m(self) -> float:
        """Distance between the stereo pair's cameras."""
        a, b = self.stereo or V1_STEREO
        return float(np.linalg.norm(self.T_frames(b, a)[:3, 3]))


def _count(n: int, what: str) -> str:
    words = {1: "a", 2: "two", 3: "three"}
    if n == 1:
        return f"at least one {what}"
    return f"{words.get(n, n)} {what}s"


def _names(names) -> str:
    return ", ".join(sorted(names)) or "none"


def _mat(value, what: str, shape: tuple[int, ...] | None) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise SchemaError(f"{what}: not a numeric array") from err
    if shape is not None and a.shape != shape:
        raise SchemaError(f"{what}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise SchemaError(f"{what}: holds NaN or infinite values")
    return a


def _number(value, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise SchemaError(f"{what}: not a number ({value!r})") from err
    if not np.isfinite(v):
        raise SchemaError(f"{what}: must be finite, got {value!r}")
    return v


def _lidar_to_dict(lid: Lidar) -> dict:
    return {
        "beams": lid.beams,
        "vertical_fov_deg": [float(v) for v in lid.vertical_fov_deg],
        "azimuth_samples": lid.azimuth_samples,
        "rate_hz": lid.rate_hz,
        "range_sigma_m": lid.range_sigma_m,
        "range_offset_m": lid.range_offset_m,
        "max_range_m": lid.max_range_m,
    }


def rig_to_dict(rig: Rig) -> dict:
    """The rig as a plain mapping of schema version 2 (what :func:`save_rig` writes)."""

    def tr(t: Transform) -> dict:
        d: dict = {"parent": t.parent, "child": t.child}
        d["matrix"] = [[float(v) for v in row] for row in t.matrix]
        d["source"] = t.source
        if t.covariance is not None:
            d["covariance"] = [[float(v) for v in row] for row in t.covariance]
        if t.rms is not None:
            d["rms"] = float(t.rms)
            d["rms_unit"] = t.rms_unit
        return d

    def on(name: str, d: dict) -> dict:
        return {"link": rig.links[name], **d} if name in rig.links else d

    def antenna(a: GnssAntenna) -> dict:
        keys = ("horizontal_sigma_m", "vertical_sigma_m", "heading_sigma_deg")
        return {k: float(getattr(a, k)) for k in keys if getattr(a, k) is not None}

    bj = rig.boom_joint
    out = {
        "schema_version": SCHEMA_VERSION,
        "name": rig.name,
        "notes": rig.notes,
        "cameras": {n: on(n, c.to_dict()) for n, c in rig.cameras.items()},
    }
    if rig.stereo is not None:
        out["stereo"] = list(rig.stereo)
    out["lidars"] = {n: on(n, _lidar_to_dict(lid)) for n, lid in rig.lidars.items()}
    out["gnss"] = {n: on(n, antenna(a)) for n, a in rig.gnss.items()}
    out["joint_sensors"] = {
        n: on(n, {"joint": j.joint, "kind": j.kind, "sigma_deg": float(j.sigma_deg)})
        for n, j in rig.joint_sensors.items()
    }
    out["transforms"] = {n: tr(t) for n, t in rig.transforms.items()}
    out["boom_joint"] = {
        "axis_point_cabin_m": [float(v) for v in bj.axis_point_cabin_m],
        "axis_direction_cabin": [float(v) for v in bj.axis_direction_cabin],
        "imu_offset_deg": float(bj.imu_offset_deg),
        "source": bj.source,
    }
    out["arm"] = {
        "boom_length_m": rig.arm.boom_length_m,
        "stick_length_m": rig.arm.stick_length_m,
        "bucket_length_m": rig.arm.bucket_length_m,
        "swing_offset_deg": rig.arm.swing_offset_deg,
        "body_boxes": [
            {
                "frame": b.frame,
                "center_m": [float(v) for v in b.center_m],
                "half_extent_m": [float(v) for v in b.half_extent_m],
            }
            for b in rig.arm.body_boxes
        ],
    }
    if bj.covariance is not None:
        out["boom_joint"]["covariance"] = [[float(v) for v in row] for row in bj.covariance]
    return out


def _mapping(d: dict, key: str, source: str, what: str) -> dict:
    v = d.get(key) or {}
    if not isinstance(v, dict):
        raise SchemaError(f"{source}: '{key}' must be a mapping of name -> {what}")
    return v


def _take_link(entry, kind: str, name: str, source: str, links: dict[str, str]):
    """``entry`` without its ``link`` key (recorded in ``links``, checked to be a link)."""
    if not isinstance(entry, dict) or "link" not in entry:
        return entry
    entry = dict(entry)
    link = entry.pop("link")
    if link not in LINKS:
        raise SchemaError(f"{source}: {kind} '{name}': link {link!r} is not one of {', '.join(LINKS)}")
    links[str(name)] = str(link)
    return entry


def _transform(n: str, t, frames: tuple[str, str], source: str) -> Transform:
    if not isinstance(t, dict) or "matrix" not in t:
        raise SchemaError(f"{source}: transform {n} needs a 'matrix' (4x4)")
    M = _mat(t["matrix"], f"{source}: {n}.matrix", (4, 4))
    if np.abs(M[:3, :3] @ M[:3, :3].T - np.eye(3)).max() > 1e-6 or np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise SchemaError(f"{source}: {n}.matrix is not a rigid transform (rotation not orthonormal)")
    if np.linalg.det(M[:3, :3]) < 0:
        raise SchemaError(f"{source}: {n}.matrix is a reflection (determinant -1), not a rotation")
    cov = None if t.get("covariance") is None else _mat(t["covariance"], f"{source}: {n}.covariance", (6, 6))
    return Transform(
        name=n,
        matrix=M,
        covariance=cov,
        rms=t.get("rms"),
        rms_unit=t.get("rms_unit"),
        source=t.get("source", ""),
        frames=frames,
    )


def _v2_frames(n: str, t, source: str) -> tuple[str, str]:
    if not isinstance(t, dict) or not t.get("parent") or not t.get("child"):
        raise SchemaError(f"{source}: transform {n} needs 'parent' and 'child' (frame names)")
    parent, child = str(t["parent"]), str(t["child"])
    if n != transform_name(parent, child):
        raise SchemaError(
            f"{source}: transform {n} has parent '{parent}' and child '{child}': its name must be "
            f"{transform_name(parent, child)}"
        )
    return parent, child


def rig_from_dict(d: dict, source: str = "rig.yaml") -> Rig:
    """A :class:`Rig` from the mapping of a rig.yaml of schema version 1 or 2 (see docs/formats.md)."""
    if not isinstance(d, dict):
        raise SchemaError(f"{source}: not a YAML mapping")
    ver = d.get("schema_version")
    if ver not in READ_VERSIONS:
        raise SchemaError(
            f"{source}: schema_version {ver!r} is not supported (this tool reads "
            f"{', '.join(str(v) for v in READ_VERSIONS)})"
        )
    links: dict[str, str] = {}
    cams = _mapping(d, "cameras", source, "camera")
    cams = {n: _take_link(c, "camera", n, source, links) for n, c in cams.items()}
    try:
        cameras = {str(n): Camera.from_dict(str(n), c) for n, c in cams.items()}
    except SchemaError as err:
        raise SchemaError(f"{source}: {err}") from err
    transforms = {}
    for n, t in _mapping(d, "transforms", source, "transform").items():
        n = str(n)
        # Version 1 names only its fixed frames, so the name splits; version 2 says them.
        frames = split_name(n) if ver == 1 else _v2_frames(n, t, source)
        transforms[n] = _transform(n, t, frames, source)
    bj = d.get("boom_joint")
    if not isinstance(bj, dict):
        raise SchemaError(
            f"{source}: missing 'boom_joint' (axis_point_cabin_m, axis_direction_cabin, imu_offset_deg)"
        )
    axis = _mat(bj.get("axis_direction_cabin"), f"{source}: boom_joint.axis_direction_cabin", (3,))
    if np.linalg.norm(axis) < 1e-9:
        raise SchemaError(f"{source}: boom_joint.axis_direction_cabin is the zero vector")
    axis = axis / np.linalg.norm(axis)
    boom = BoomJoint(
        axis_point_cabin_m=tuple(
            _mat(bj.get("axis_point_cabin_m"), f"{source}: boom_joint.axis_point_cabin_m", (3,))
        ),
        axis_direction_cabin=tuple(axis),
        imu_offset_deg=_number(bj.get("imu_offset_deg", 0.0), f"{source}: boom_joint.imu_offset_deg"),
        # Its size depends on which parameters s2v estimated; only its values are checked here.
        covariance=None
        if bj.get("covariance") is None
        else _mat(bj["covariance"], f"{source}: boom_joint.covariance", None),
        source=str(bj.get("source", "")),
    )
    lidars = {}
    for n, lid in _mapping(d, "lidars", source, "lidar").items():
        lid = _take_link(lid, "lidar", n, source, links)
        if not isinstance(lid, dict):
            raise SchemaError(f"{source}: lidar '{n}' must be a mapping (beams, range_sigma_m, ...)")
        try:
            lidars[n] = Lidar(name=n, **{k: tuple(v) if isinstance(v, list) else v for k, v in lid.items()})
        except TypeError as err:
            raise SchemaError(f"{source}: lidar '{n}': {err}") from err
        for f in ("range_sigma_m", "max_range_m", "rate_hz"):
            if not _number(getattr(lidars[n], f), f"{source}: lidars.{n}.{f}") > 0:
                raise SchemaError(f"{source}: lidars.{n}.{f} must be > 0")
        _number(lidars[n].range_offset_m, f"{source}: lidars.{n}.range_offset_m")
    gnss = {}
    for n, a in _mapping(d, "gnss", source, "GNSS antenna").items():
        a = _take_link(a if a is not None else {}, "GNSS antenna", n, source, links)
        if not isinstance(a, dict):
            raise SchemaError(
                f"{source}: GNSS antenna '{n}' must be a mapping (link, horizontal_sigma_m, ...)"
            )
        try:
            gnss[str(n)] = GnssAntenna(
                name=str(n), **{k: _positive(v, f"{source}: gnss.{n}.{k}") for k, v in a.items()}
            )
        except TypeError as err:
            raise SchemaError(f"{source}: GNSS antenna '{n}': {err}") from err
    joint_sensors = {}
    for n, j in _mapping(d, "joint_sensors", source, "joint sensor").items():
        j = _take_link(j, "joint sensor", n, source, links)
        if not isinstance(j, dict) or j.get("joint") not in JOINTS or "sigma_deg" not in j:
            raise SchemaError(
                f"{source}: joint sensor '{n}' needs 'joint' (one of {', '.join(JOINTS)}) and 'sigma_deg'"
            )
        joint_sensors[str(n)] = JointSensor(
            name=str(n),
            joint=str(j["joint"]),
            sigma_deg=_positive(j["sigma_deg"], f"{source}: joint_sensors.{n}.sigma_deg"),
            kind=str(j.get("kind", "imu")),
        )
    stereo = d.get("stereo")
    if stereo is not None:
        if not isinstance(stereo, list) or len(stereo) != 2 or stereo[0] == stereo[1]:
            raise SchemaError(f"{source}: 'stereo' must name two different cameras, e.g. [left, right]")
        for c in stereo:
            if c not in cameras:
                raise SchemaError(f"{source}: stereo names camera '{c}', but the rig has no camera '{c}'")
        stereo = (str(stereo[0]), str(stereo[1]))
    a = d.get("arm") or {}
    if not isinstance(a, dict):
        raise SchemaError(f"{source}: 'arm' must be a mapping")
    try:
        boxes = tuple(
            Box(
                frame=str(b["frame"]),
                center_m=tuple(_mat(b["center_m"], f"{source}: arm.body_boxes.center_m", (3,))),
                half_extent_m=tuple(
                    _mat(b["half_extent_m"], f"{source}: arm.body_boxes.half_extent_m", (3,))
                ),
            )
            for b in a.get("body_boxes", [])
        )
        nums = {k: _number(v, f"{source}: arm.{k}") for k, v in a.items() if k != "body_boxes"}
        arm = Arm(**nums, body_boxes=boxes)
    except (TypeError, KeyError) as err:
        raise SchemaError(f"{source}: arm: {err}") from err
    rig = Rig(
        cameras=cameras,
        transforms=transforms,
        boom_joint=boom,
        lidars=lidars,
        arm=arm,
        name=str(d.get("name", "rig")),
        notes=str(d.get("notes", "")),
        gnss=gnss,
        joint_sensors=joint_sensors,
        stereo=stereo,
        links=links,
        source=source,
    )
    if ver == 1 and source not in _NOTED_V1:
        # Once per file and process: a pipeline reads the same rig in several stages.
        _NOTED_V1.add(source)
        log.info("%s: rig.yaml schema version 1, converted on load (saving it writes version 2)", source)
    # A sensor without a chain of transforms to its link is allowed (a c2c-only rig): the stage that
    # places it says so (Rig.T_frames).
    return rig


_NOTED_V1: set[str] = set()
"""Version-1 files already noted in this process."""


def _positive(value, what: str) -> float:
    v = _number(value, what)
    if not v > 0:
        raise SchemaError(f"{what} must be > 0")
    return v


def load_rig(path: str | os.PathLike, require: tuple[str, ...] = ()) -> Rig:
    """Read and validate ``rig.yaml``; ``require`` names transforms/cameras the caller needs."""
    path = Path(path)
    if not path.is_file():
        raise InputDataError(f"rig file not found: {path} (pass `rig=PATH`)")
    try:
        d = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise SchemaError(f"{path}: not valid YAML ({err})") from err
    rig = rig_from_dict(d, str(path))
    for r in require:
        if r.startswith("T_"):
            rig.T(r)
        else:
            rig.camera(r)
    return rig


def save_rig(rig: Rig, path: str | os.PathLike) -> Path:
    """Write ``rig.yaml`` atomically (temporary file then rename)."""
    path = Path(path)
    text = "# inspect rig, see docs/formats.md\n" + yaml.safe_dump(
        rig_to_dict(rig), sort_keys=False, default_flow_style=None, width=200
    )
    atomic_write_text(path, text)
    return path


def atomic_write_text(path: Path, text: str) -> None:
    from .io.atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(text)
