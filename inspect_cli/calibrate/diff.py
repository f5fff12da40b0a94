"""How two calibrations differ, transform by transform and camera by camera.

Used to see how far vibration has moved a calibration since the last one, and in our tests and
benchmarks against the simulator's ``truth/rig.yaml``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import invert, rotation_angle_deg
from ..rig import Rig, load_rig


@dataclass(frozen=True)
class TransformDiff:
    name: str
    rotation_deg: float
    """Angle of ``inv(T_a) @ T_b``."""
    translation_m: float
    """Distance between the two translations."""
    source_a: str
    source_b: str


@dataclass(frozen=True)
class CameraDiff:
    name: str
    focal_px: float
    """Largest of |fu_a - fu_b|, |fv_a - fv_b|."""
    principal_px: float
    """Distance between the principal points."""
    resolution_equal: bool


@dataclass(frozen=True)
class RigDiff:
    transforms: tuple[TransformDiff, ...]
    cameras: tuple[CameraDiff, ...]
    boom_joint: dict
    """``axis_deg`` between axis directions, ``axis_distance_m`` between the axis lines (at the point of A),
    ``imu_offset_deg`` difference (B - A)."""
    only_in_a: tuple[str, ...]
    only_in_b: tuple[str, ...]

    def summary(self) -> dict:
        return {
            "transforms": [
                {
                    "name": t.name,
                    "rotation_deg": t.rotation_deg,
                    "translation_m": t.translation_m,
                    "source_a": t.source_a,
                    "source_b": t.source_b,
                }
                for t in self.transforms
            ],
            "cameras": [
                {
                    "name": c.name,
                    "focal_px": c.focal_px,
                    "principal_px": c.principal_px,
                    "resolution_equal": c.resolution_equal,
                }
                for c in self.cameras
            ],
            "boom_joint": self.boom_joint,
            "only_in_a": list(self.only_in_a),
            "only_in_b": list(self.only_in_b),
        }

    def transform(self, name: str) -> TransformDiff:
        return next(t for t in self.transforms if t.name == name)

    def camera(self, name: str) -> CameraDiff:
        return next(c for c in self.cameras if c.name == name)


def transform_diff(name: str, Ta: np.ndarray, Tb: np.ndarray, sa: str = "", sb: str = "") -> TransformDiff:
    D = invert(Ta) @ Tb
    return TransformDiff(
        name, float(rotation_angle_deg(D[:3, :3])), float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])), sa, sb
    )


def diff_rigs(a: Rig, b: Rig) -> RigDiff:
    """Differences between rigs ``a`` and ``b`` (transforms found directly or as inverses)."""
    names = sorted(set(a.transforms) | set(b.transforms))
    trs = []
    only_a, only_b = [], []
    for n in names:
        try:
            Ta = a.T(n)
        except Exception:
            only_b.append(n)
            continue
        try:
            Tb = b.T(n)
        except Exception:
            only_a.append(n)
            continue
        sa = a.transforms[n].source if n in a.transforms else "inverse"
        sb = b.transforms[n].source if n in b.transforms else "inverse"
        trs.append(transform_diff(n, Ta, Tb, sa, sb))
    cams = []
    for n in sorted(set(a.cameras) & set(b.cameras)):
        ca, cb = a.cameras[n], b.cameras[n]
        fa, fb = np.array(ca.intrinsics), np.array(cb.intrinsics)
        cams.append(
            CameraDiff(
                n,
                float(np.abs(fa[:2] - fb[:2]).max()),
                float(np.linalg.norm(fa[2:] - fb[2:])),
                tuple(ca.resolution) == tuple(cb.resolution),
            )
        )
    only_a += [f"camera:{n}" for n in sorted(set(a.cameras) - set(b.cameras))]
    only_b += [f"camera:{n}" for n in sorted(set(b.cameras) - set(a.cameras))]
    ja, jb = a.boom_joint, b.boom_joint
    da, db = np.array(ja.axis_direction_cabin), np.array(jb.axis_direction_cabin)
    pa, pb = np.array(ja.axis_point_cabin_m), np.array(jb.axis_point_cabin_m)
    v = pb - pa
    dist = float(np.linalg.norm(v - np.dot(v, db) * db))
    joint = {
        "axis_deg": float(np.degrees(np.arccos(np.clip(np.dot(da, db), -1, 1)))),
        "axis_distance_m": dist,
        "imu_offset_deg": float(jb.imu_offset_deg - ja.imu_offset_deg),
        "source_a": ja.source,
        "source_b": jb.source,
    }
    return RigDiff(tuple(trs), tuple(cams), joint, tuple(only_a), tuple(only_b))


def run(path_a: str | Path, path_b: str | Path) -> RigDiff:
    """Compare two rig.yaml files."""
    return diff_rigs(load_rig(path_a), load_rig(path_b))
