"""The rig: cameras, LiDARs, transforms between sensors and the excavator's links, and the boom joint.

Stored as one plain YAML file (``rig.yaml``, see docs/formats.md). Transforms follow ``T_a_b``
(``p_a = T_a_b @ p_b``). Frames: ``vehicle``, ``cabin``, ``boom``, ``stick``, ``bucket`` (links),
``left``, ``right`` (OpenCV camera frames), ``lidar_boom``, ``lidar_cabin`` (LiDAR frames, z = spin axis).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

from .camera import Camera
from .errors import InputDataError, SchemaError

SCHEMA_VERSION = 1
REQUIRED_TRANSFORMS = ("T_boom_left", "T_right_left", "T_boom_lidar_boom", "T_cabin_lidar_cabin")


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

    @property
    def parent(self) -> str:
        return _split(self.name)[0]

    @property
    def child(self) -> str:
        return _split(self.name)[1]

    def sigma(self) -> tuple[float, float] | None:
        """1-sigma rotation (deg) and translation (m) magnitudes from the covariance."""
        if self.covariance is None:
            return None
        c = np.asarray(self.covariance)
        return math.degrees(math.sqrt(np.trace(c[:3, :3]))), math.sqrt(np.trace(c[3:, 3:]))


def _split(name: str) -> tuple[str, str]:
    """Parent and child frame of ``T_parent_child``; frame names may hold underscores (``lidar_boom``)."""
    if not name.startswith("T_"):
        raise SchemaError(f"transform name '{name}' must be T_<parent>_<child>")
    rest = name[2:]
    for frame in sorted(FRAMES, key=len, reverse=True):
        if rest.startswith(frame + "_") and rest[len(frame) + 1 :] in FRAMES:
            return frame, rest[len(frame) + 1 :]
    raise SchemaError(f"transform name '{name}': frames must be two of {sorted(FRAMES)}")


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
    cameras: dict[str, Camera]
    transforms: dict[str, Transform]
    boom_joint: BoomJoint
    lidars: dict[str, Lidar] = field(default_factory=dict)
    arm: Arm = field(default_factory=Arm)
    name: str = "rig"
    notes: str = ""

    def T(self, name: str) -> np.ndarray:
        """A transform by name; the inverse is found too (``T_left_boom`` from ``T_boom_left``)."""
        if name in self.transforms:
            return self.transforms[name].matrix
        a, b = _split(name)
        inv = f"T_{b}_{a}"
        if inv in self.transforms:
            from .geometry import invert

            return invert(self.transforms[inv].matrix)
        raise SchemaError(f"rig '{self.name}' has no transform {name} (nor {inv})")

    def camera(self, name: str) -> Camera:
        if name not in self.cameras:
            raise SchemaError(f"rig '{self.name}' has no camera '{name}' (has: {sorted(self.cameras)})")
        return self.cameras[name]

    def with_transform(self, tr: Transform) -> Rig:
        return replace(self, transforms={**self.transforms, tr.name: tr})

    def with_camera(self, cam: Camera) -> Rig:
        return replace(self, cameras={**self.cameras, cam.name: cam})

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T("T_right_left")[:3, 3]))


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


def rig_to_dict(rig: Rig) -> dict:
    def tr(t: Transform) -> dict:
        d: dict = {"matrix": [[float(v) for v in row] for row in t.matrix], "source": t.source}
        if t.covariance is not None:
            d["covariance"] = [[float(v) for v in row] for row in t.covariance]
        if t.rms is not None:
            d["rms"] = float(t.rms)
            d["rms_unit"] = t.rms_unit
        return d

    bj = rig.boom_joint
    out = {
        "schema_version": SCHEMA_VERSION,
        "name": rig.name,
        "notes": rig.notes,
        "cameras": {n: c.to_dict() for n, c in rig.cameras.items()},
        "lidars": {
            n: {
                "beams": lid.beams,
                "vertical_fov_deg": [float(v) for v in lid.vertical_fov_deg],
                "azimuth_samples": lid.azimuth_samples,
                "rate_hz": lid.rate_hz,
                "range_sigma_m": lid.range_sigma_m,
                "range_offset_m": lid.range_offset_m,
                "max_range_m": lid.max_range_m,
            }
            for n, lid in rig.lidars.items()
        },
        "transforms": {n: tr(t) for n, t in rig.transforms.items()},
        "boom_joint": {
            "axis_point_cabin_m": [float(v) for v in bj.axis_point_cabin_m],
            "axis_direction_cabin": [float(v) for v in bj.axis_direction_cabin],
            "imu_offset_deg": float(bj.imu_offset_deg),
            "source": bj.source,
        },
        "arm": {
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
        },
    }
    if bj.covariance is not None:
        out["boom_joint"]["covariance"] = [[float(v) for v in row] for row in bj.covariance]
    return out


def rig_from_dict(d: dict, source: str = "rig.yaml") -> Rig:
    if not isinstance(d, dict):
        raise SchemaError(f"{source}: not a YAML mapping")
    ver = d.get("schema_version")
    if ver != SCHEMA_VERSION:
        raise SchemaError(
            f"{source}: schema_version {ver!r} is not supported (this tool reads {SCHEMA_VERSION})"
        )
    cams = d.get("cameras") or {}
    if not isinstance(cams, dict):
        raise SchemaError(f"{source}: 'cameras' must be a mapping of name -> camera")
    try:
        cameras = {str(n): Camera.from_dict(str(n), c) for n, c in cams.items()}
    except SchemaError as err:
        raise SchemaError(f"{source}: {err}") from err
    transforms = {}
    for n, t in (d.get("transforms") or {}).items():
        _split(n)
        if not isinstance(t, dict) or "matrix" not in t:
            raise SchemaError(f"{source}: transform {n} needs a 'matrix' (4x4)")
        M = _mat(t["matrix"], f"{source}: {n}.matrix", (4, 4))
        if (
            np.abs(M[:3, :3] @ M[:3, :3].T - np.eye(3)).max() > 1e-6
            or np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-9
        ):
            raise SchemaError(f"{source}: {n}.matrix is not a rigid transform (rotation not orthonormal)")
        if np.linalg.det(M[:3, :3]) < 0:
            raise SchemaError(f"{source}: {n}.matrix is a reflection (determinant -1), not a rotation")
        cov = (
            None
            if t.get("covariance") is None
            else _mat(t["covariance"], f"{source}: {n}.covariance", (6, 6))
        )
        transforms[n] = Transform(
            name=n,
            matrix=M,
            covariance=cov,
            rms=t.get("rms"),
            rms_unit=t.get("rms_unit"),
            source=t.get("source", ""),
        )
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
    lids = d.get("lidars") or {}
    if not isinstance(lids, dict):
        raise SchemaError(f"{source}: 'lidars' must be a mapping of name -> lidar")
    for n, lid in lids.items():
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
    return Rig(
        cameras=cameras,
        transforms=transforms,
        boom_joint=boom,
        lidars=lidars,
        arm=arm,
        name=str(d.get("name", "rig")),
        notes=str(d.get("notes", "")),
    )


def load_rig(path: str | os.PathLike, require: tuple[str, ...] = ()) -> Rig:
    """Read and validate ``rig.yaml``; ``require`` names transforms/cameras the caller needs."""
    path = Path(path)
    if not path.is_file():
        raise InputDataError(f"rig file not found: {path} (pass --rig PATH)")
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
