"""JointState positions to frames.csv joint readings: roles, signs, offsets, absolute pitches made relative."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .config import ROLES, RoleConfig


def readings_deg(
    positions_rad: np.ndarray, roles: Mapping[str, RoleConfig], boom_offset_deg: float
) -> np.ndarray:
    """Joint readings ``(N, 4)`` in degrees (swing, boom, stick, bucket) as frames.csv keeps them.

    ``positions_rad`` ``(N, 4)`` are the JointState positions of the four roles' joints, in ROLES order.
    Each becomes ``sign * degrees(position) + offset_deg``. frames.csv holds the stick relative to the
    boom and the bucket relative to the stick; a role marked ``absolute`` (the link's own pitch, from a
    machine-control IMU) is made relative by subtracting the previous link's pitch. The boom's pitch is
    its true angle, reading + ``boom_offset_deg`` (the rig's ``boom_joint.imu_offset_deg``), the cabin
    being level.
    """
    p = np.asarray(positions_rad, dtype=np.float64)
    r = np.empty_like(p)
    for k, role in enumerate(ROLES):
        c = roles.get(role, RoleConfig(name=role))
        r[:, k] = c.sign * np.degrees(p[:, k]) + c.offset_deg
    out = r.copy()
    pitch_prev = r[:, 1] + boom_offset_deg
    for k, role in ((2, "stick"), (3, "bucket")):
        c = roles.get(role, RoleConfig(name=role))
        if c.absolute:
            out[:, k] = r[:, k] - pitch_prev
            pitch_prev = r[:, k]
        else:
            pitch_prev = pitch_prev + r[:, k]
    return out


def positions_rad(
    readings: np.ndarray, roles: Mapping[str, RoleConfig], boom_offset_deg: float
) -> np.ndarray:
    """The inverse of ``readings_deg``: JointState positions ``(N, 4)`` (rad) that give these readings (deg)."""
    r = np.asarray(readings, dtype=np.float64).copy()
    pitch_prev = r[:, 1] + boom_offset_deg
    for k, role in ((2, "stick"), (3, "bucket")):
        c = roles.get(role, RoleConfig(name=role))
        pitch = pitch_prev + r[:, k]
        if c.absolute:
            r[:, k] = pitch
        pitch_prev = pitch
    p = np.empty_like(r)
    for k, role in enumerate(ROLES):
        c = roles.get(role, RoleConfig(name=role))
        p[:, k] = np.radians((r[:, k] - c.offset_deg) / c.sign)
    return p
