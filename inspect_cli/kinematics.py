"""Excavator forward kinematics: vehicle -> cabin (swing) -> boom -> stick -> bucket, and the sensors.

Vehicle frame: x forward, y left, z up, origin on the swing axis at ground level. The cabin frame
coincides with the vehicle frame at swing 0 and turns about z. The boom frame has its origin on the
boom axis (``BoomJoint.axis_point_cabin_m``) and coincides in orientation with the cabin at boom
angle 0 (boom horizontal, pointing along +x). Stick and bucket joints sit at the ends of the
previous link (its +x at ``*_length_m``) and turn about the same axis direction.
All functions are vectorised over a leading axis of joint readings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import make_T, rot_axis_angle, rot_z
from .rig import Rig


@dataclass(frozen=True)
class Joints:
    """Joint angles of N instants, in radians, already corrected for sensor offsets."""

    swing_rad: np.ndarray
    boom_rad: np.ndarray
    stick_rad: np.ndarray
    bucket_rad: np.ndarray

    def __len__(self) -> int:
        return int(np.asarray(self.swing_rad).size)


def joints_from_readings(rig: Rig, swing_deg, boom_deg, stick_deg, bucket_deg) -> Joints:
    """Joint readings (encoder/IMU, degrees) to true joint angles with the rig's offsets applied."""
    return Joints(
        swing_rad=np.radians(np.asarray(swing_deg, float) + rig.arm.swing_offset_deg),
        boom_rad=np.radians(np.asarray(boom_deg, float) + rig.boom_joint.imu_offset_deg),
        stick_rad=np.radians(np.asarray(stick_deg, float)),
        bucket_rad=np.radians(np.asarray(bucket_deg, float)),
    )


def T_vehicle_cabin(swing_rad: np.ndarray) -> np.ndarray:
    s = np.atleast_1d(np.asarray(swing_rad, float))
    return make_T(rot_z(s), np.zeros((s.size, 3)))


def T_cabin_boom(rig: Rig, boom_rad: np.ndarray) -> np.ndarray:
    b = np.atleast_1d(np.asarray(boom_rad, float))
    bj = rig.boom_joint
    return make_T(
        rot_axis_angle(np.array(bj.axis_direction_cabin), b),
        np.broadcast_to(bj.axis_point_cabin_m, (b.size, 3)),
    )


def _link(rig: Rig, length_m: float, angle_rad: np.ndarray) -> np.ndarray:
    a = np.atleast_1d(np.asarray(angle_rad, float))
    # The arm joints are parallel to the boom axis; in the boom frame that is the cabin-frame direction
    # rotated with the boom, which at angle 0 is the same vector.
    t = np.broadcast_to([length_m, 0.0, 0.0], (a.size, 3))
    return make_T(rot_axis_angle(np.array(rig.boom_joint.axis_direction_cabin), a), t)


def link_poses(rig: Rig, j: Joints) -> dict[str, np.ndarray]:
    """``T_vehicle_<link>`` stacks ``(N, 4, 4)`` for cabin, boom, stick and bucket."""
    T_v_c = T_vehicle_cabin(j.swing_rad)
    T_v_b = T_v_c @ T_cabin_boom(rig, j.boom_rad)
    T_v_s = T_v_b @ _link(rig, rig.arm.boom_length_m, j.stick_rad)
    T_v_k = T_v_s @ _link(rig, rig.arm.stick_length_m, j.bucket_rad)
    return {
        "vehicle": np.broadcast_to(np.eye(4), T_v_c.shape).copy(),
        "cabin": T_v_c,
        "boom": T_v_b,
        "stick": T_v_s,
        "bucket": T_v_k,
    }


def bucket_tip_vehicle(rig: Rig, j: Joints) -> np.ndarray:
    """Bucket tip positions ``(N, 3)`` in the vehicle frame."""
    T = link_poses(rig, j)["bucket"]
    return T[:, :3, 3] + T[:, :3, 0] * rig.arm.bucket_length_m


def T_vehicle_sensor(rig: Rig, j: Joints, sensor: str) -> np.ndarray:
    """Pose stack ``(N, 4, 4)`` of any of the rig's sensors (a camera, a LiDAR, ...) in the vehicle frame."""
    T_link = link_poses(rig, j)[rig.link_of(sensor)]
    return T_link @ rig.T_link_sensor(sensor)
