"""What a swing sweep's GNSS fixes and headings determine of the placement (issue 19's observability study):
the Jacobian of placement_model's observations, rank deficient along the predicted directions for a swing
alone, full rank once a straight drive, the cameras' view of it and a tape of the antenna height are added."""

from __future__ import annotations

import math

import numpy as np

from inspect_cli.georef import T_site_vehicle_from
from inspect_cli.placement_model import (
    PARAMETERS,
    Fixes,
    drive_direction_rows,
    fix_jacobian,
    null_space,
    swing_null_directions,
    tape_rows,
    theta_of,
)
from inspect_cli.simulate import rigs

RTOL = 1e-9
"""A singular value below this fraction of the largest is a null direction: rounding of the central
differences is ~1e-11 here, the weakest observed direction (the tilt along the arc) ~2e-3."""


def _fixes(swing_rad, along_m):
    n = len(swing_rad)
    return Fixes(swing_rad, along_m, np.tile([0.014, 0.014, 0.025], (n, 1)), np.full(n, 0.07))


def _setup():
    theta = theta_of(
        T_site_vehicle_from(674_000.0, 6_580_000.0, 30.0, 37.0), rigs.nominal_T_cabin_gnss(), 0.0
    )
    t = np.arange(0.0, 60.0, 0.5)
    swing = np.radians(-30.0 + 60.0 * (1 - np.cos(np.pi * t / 60.0)) / 2)
    sweep = fix_jacobian(theta, _fixes(swing, np.zeros_like(t)))
    td = np.arange(0.0, 20.0, 0.5)
    drive = fix_jacobian(theta, _fixes(np.zeros_like(td), td / 2.0))
    return theta, sweep, drive


def _spanned(N: np.ndarray, directions: list[np.ndarray]) -> float:
    """Largest distance of a unit null vector from the span of ``directions``."""
    D = np.stack(directions, axis=1)
    Q, _ = np.linalg.qr(D)
    return float(np.max(np.linalg.norm(N - Q @ (Q.T @ N), axis=0)))


def test_swing_alone_misses_exactly_the_predicted_directions():
    theta, sweep, _ = _setup()
    s, N = null_space(sweep, RTOL)
    assert N.shape[1] == 3, s
    pred = swing_null_directions(theta)
    for name, n in pred.items():
        assert np.linalg.norm(sweep @ n) < RTOL * s[0] * np.linalg.norm(n), name
    assert _spanned(N, list(pred.values())) < 1e-6
    # What it does determine: the lever arm's radius and the swing axis's tilt (roll and pitch).
    L = theta[6:8]
    radius = np.zeros(len(PARAMETERS))
    radius[6:8] = L / np.linalg.norm(L)
    for u in (radius, np.eye(len(PARAMETERS))[4], np.eye(len(PARAMETERS))[5]):
        assert np.linalg.norm(N.T @ u) < 1e-6
    # ... and not the survey's azimuth (yaw + swing offset) nor its height.
    az = np.zeros(len(PARAMETERS))
    az[3] = az[10] = 1.0
    assert np.linalg.norm(N.T @ az) > 0.1 and np.linalg.norm(N.T @ np.eye(len(PARAMETERS))[2]) > 0.1


def test_a_straight_drive_seen_by_the_cameras_and_a_tape_give_full_rank():
    theta, sweep, drive = _setup()
    cams = drive_direction_rows(1, 0.05)
    # GNSS of the drive alone: the course fixes the vehicle's azimuth, but the heading offset still
    # trades against the swing offset (and the lever arm's turn); the antenna height stays unseen.
    _, N = null_space(np.r_[sweep, drive], RTOL)
    assert N.shape[1] == 2
    # The cameras' direction of travel pins the swing offset: only the antenna height is left.
    _, N = null_space(np.r_[sweep, drive, cams], RTOL)
    assert N.shape[1] == 1
    h = swing_null_directions(theta)["vehicle height vs antenna height"]
    assert abs(abs(N[:, 0] @ h) / np.linalg.norm(h) - 1) < 1e-9
    s, N = null_space(np.r_[sweep, drive, cams, tape_rows({"lever_z": 0.01})], RTOL)
    assert N.shape[1] == 0 and s[-1] > 1e-4 * s[0]
    assert math.isfinite(s[-1])
