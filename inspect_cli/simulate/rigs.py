"""The simulated excavator's rig: the true one, and the nominal (CAD) one a user starts from."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..camera import Camera
from ..geometry import invert, make_T, perturb, rot_axis_angle
from ..rig import Arm, BoomJoint, Box, Lidar, Rig, Transform

BOOM_SURVEY_DEG = 20.0
"""Boom angle held during the survey sweep."""

GNSS_PRIMARY_CABIN_M = (-1.6, -0.9, 3.1)
"""CAD place of the primary antenna's phase centre: rear right corner of the cabin roof, 10 cm above it."""
GNSS_HEADING_OFFSET_DEG = 90.0
"""CAD direction of the baseline (primary -> secondary antenna) from the cabin's +x, about +z: the
secondary sits at the rear left corner, 1.8 m across the roof, so the antennas are side by side."""
GNSS_BASELINE_M = 1.8
"""Distance between the antennas (the heading noise of a dual-antenna receiver scales with 1 / baseline)."""


def nominal_T_cabin_gnss() -> np.ndarray:
    """``T_cabin_gnss`` from CAD: origin at the primary antenna, x along the baseline, z up."""
    return make_T(
        rot_axis_angle(np.array([0, 0, 1.0]), np.radians(GNSS_HEADING_OFFSET_DEG)), GNSS_PRIMARY_CABIN_M
    )


def true_T_cabin_gnss(
    lever_arm_sigma_m: float, heading_offset_sigma_deg: float, rng: np.random.Generator
) -> np.ndarray:
    """The as-built ``T_cabin_gnss``: the CAD one with a random lever arm error (per axis) and baseline turn.

    Four normal draws whatever the sigmas, so that a zero sigma changes no later draw.
    """
    dt, dh = rng.normal(size=3), rng.normal()
    R = rot_axis_angle(
        np.array([0, 0, 1.0]), np.radians(GNSS_HEADING_OFFSET_DEG + heading_offset_sigma_deg * dh)
    )
    return make_T(R, np.asarray(GNSS_PRIMARY_CABIN_M) + lever_arm_sigma_m * dt)


def with_gnss(rig: Rig, T_cabin_gnss: np.ndarray, source: str) -> Rig:
    """``rig`` with the cabin's GNSS antenna frame ``T_cabin_gnss`` (source ``nominal`` or ``truth``)."""
    return rig.with_transform(Transform("T_cabin_gnss", T_cabin_gnss, source=source))


def _camera_mount(along_m: float, below_m: float, lateral_m: float, down_deg: float) -> np.ndarray:
    """``T_boom_cam`` for an OpenCV camera under the boom, optical axis ``down_deg`` below the boom's +x."""
    a = np.radians(down_deg)
    z = np.array([np.cos(a), 0.0, -np.sin(a)])
    x = np.array([0.0, -1.0, 0.0])  # image right = the excavator's right (-y)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), [along_m, lateral_m, -below_m])


def nominal_rig() -> Rig:
    """The CAD rig: round numbers from the drawings, no calibration."""
    left = Camera("left", (900.0, 900.0, 639.5, 359.5), (1280, 720), "radtan", (-0.10, 0.04, 0.0, 0.0, 0.0))
    right = replace(left, name="right")
    baseline_m = 0.25
    T_boom_left = _camera_mount(3.0, 0.35, baseline_m / 2, 75.0)
    T_right_left = make_T(np.eye(3), [-baseline_m, 0.0, 0.0])
    # Boom LiDAR under the boom, spin axis (its z) parallel to the boom axis (boom -y): it sweeps the
    # vertical plane ahead. Its x points along the boom.
    R_bl = np.stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]], axis=1)
    T_boom_lidar_boom = make_T(R_bl, [2.4, 0.0, -0.75])
    # Cabin LiDAR on the cabin's left side, spin axis tilted 10 degrees forward.
    T_cabin_lidar_cabin = make_T(rot_axis_angle(np.array([0, 1.0, 0]), np.radians(10.0)), [0.4, 1.4, 2.9])
    boxes = (
        Box(
            "cabin", (-1.2, -0.1, 1.7), (1.8, 1.2, 1.3)
        ),  # cabin and engine housing; the cabin LiDAR is beside it
        Box("boom", (2.85, 0.0, 0.0), (2.95, 0.45, 0.45)),
        Box("stick", (1.45, 0.0, 0.0), (1.55, 0.3, 0.3)),
        Box("bucket", (0.7, 0.0, 0.0), (0.8, 0.65, 0.5)),
    )
    arm = Arm(
        boom_length_m=5.7, stick_length_m=2.9, bucket_length_m=1.4, swing_offset_deg=0.0, body_boxes=boxes
    )
    lidars = {
        "lidar_boom": Lidar("lidar_boom", 64, (-22.5, 22.5), 1024, 10.0, 0.03, 0.0, 60.0),
        "lidar_cabin": Lidar("lidar_cabin", 64, (-22.5, 22.5), 1024, 10.0, 0.03, 0.0, 60.0),
    }
    tr = {
        n: Transform(n, M, source="nominal")
        for n, M in {
            "T_boom_left": T_boom_left,
            "T_right_left": T_right_left,
            "T_boom_lidar_boom": T_boom_lidar_boom,
            "T_cabin_lidar_cabin": T_cabin_lidar_cabin,
        }.items()
    }
    joint = BoomJoint((0.6, 0.0, 2.1), (0.0, -1.0, 0.0), 0.0)
    return Rig(
        cameras={"left": left, "right": right},
        transforms=tr,
        boom_joint=joint,
        lidars=lidars,
        arm=arm,
        name="nominal",
    )


def true_rig(rng: np.random.Generator) -> Rig:
    """The as-built rig: the nominal one with CAD-level errors (about 1 degree, a few cm) and real lens parameters."""
    nom = nominal_rig()
    left = replace(
        nom.cameras["left"],
        intrinsics=tuple(np.array([900.0, 900.0, 639.5, 359.5]) + rng.normal(0, [6, 6, 4, 4])),
        distortion_coeffs=(-0.12 + rng.normal(0, 0.005), 0.05 + rng.normal(0, 0.003), 4e-4, -3e-4, 0.0),
    )
    right = replace(
        nom.cameras["right"],
        intrinsics=tuple(np.array([900.0, 900.0, 639.5, 359.5]) + rng.normal(0, [6, 6, 4, 4])),
        distortion_coeffs=(-0.12 + rng.normal(0, 0.005), 0.05 + rng.normal(0, 0.003), -2e-4, 5e-4, 0.0),
    )
    # The stereo pair is machined as one part: its error is small (0.3 deg, 3 mm), unlike the mounts.
    T_right_left = perturb(nom.T("T_right_left"), 0.3, 0.003, rng)
    trs = {
        "T_boom_left": perturb(nom.T("T_boom_left"), 1.0, 0.03, rng),
        "T_right_left": T_right_left,
        "T_boom_lidar_boom": perturb(nom.T("T_boom_lidar_boom"), 1.0, 0.03, rng),
        "T_cabin_lidar_cabin": perturb(nom.T("T_cabin_lidar_cabin"), 1.0, 0.03, rng),
    }
    axis = rot_axis_angle(rng.normal(size=3), np.radians(0.5)) @ np.array(nom.boom_joint.axis_direction_cabin)
    joint = BoomJoint(
        tuple(np.array(nom.boom_joint.axis_point_cabin_m) + rng.normal(0, 0.02, 3)),
        tuple(axis),
        float(rng.normal(0, 0.5)),
        source="truth",
    )
    lidars = {
        "lidar_boom": replace(nom.lidars["lidar_boom"], range_offset_m=0.02),
        "lidar_cabin": replace(nom.lidars["lidar_cabin"], range_offset_m=-0.015),
    }
    arm = replace(nom.arm, swing_offset_deg=float(rng.normal(0, 0.3)))
    return Rig(
        cameras={"left": left, "right": right},
        transforms={n: Transform(n, M, source="truth") for n, M in trs.items()},
        boom_joint=joint,
        lidars=lidars,
        arm=arm,
        name="truth",
    )


RIG_KINDS = ("standard", "one-lidar", "stereo-only")
"""The simulated machine's sensor sets: ``standard`` (the stereo pair on the boom, the boom and cabin
LiDARs), ``one-lidar`` (without the cabin LiDAR), ``stereo-only`` (the stereo pair alone)."""
_DROPPED = {"standard": (), "one-lidar": ("lidar_cabin",), "stereo-only": ("lidar_boom", "lidar_cabin")}


def rig_of_kind(rig: Rig, kind: str) -> Rig:
    """``rig`` with only the sensors of ``kind`` (one of :data:`RIG_KINDS`); the others' transforms go too.

    The sensors kept are the same as in ``rig`` (the same draws of :func:`true_rig`), so a site of
    another kind sees the same machine, less some sensors.
    """
    drop = set(_DROPPED[kind])
    if not drop:
        return rig
    return replace(
        rig,
        lidars={n: v for n, v in rig.lidars.items() if n not in drop},
        transforms={n: t for n, t in rig.transforms.items() if not {t.parent, t.child} & drop},
        links={n: v for n, v in rig.links.items() if n not in drop},
    )


def scaled_rig(rig: Rig, factor: float) -> Rig:
    """The same rig with camera resolution scaled (tiny preset)."""
    return replace(rig, cameras={n: c.scaled(factor) for n, c in rig.cameras.items()})


__all__ = [
    "RIG_KINDS",
    "rig_of_kind",
    "nominal_rig",
    "true_rig",
    "scaled_rig",
    "invert",
    "BOOM_SURVEY_DEG",
    "nominal_T_cabin_gnss",
    "true_T_cabin_gnss",
    "with_gnss",
]
