"""The joint board-plane + scene-ICP l2l solver (``refine_planes_scene_joint``, benchmark code measured and not
adopted: tests/benchmarks/l2l_compare.py) and the sparse range-residual plane solver on synthetic data.

Two LiDARs above a flat ground see a set of boards (one scan each, as in the lidar_camera capture) and
the ground (the static scene besides the boards). Noise-free data must give the truth to 1e-3 deg and
0.1 mm (issue 6); with range noise the joint estimate must be no worse than the board planes alone by
more than twice the planes-only 1-sigma (the scene adds information; it must not pull the result away).
"""

from __future__ import annotations

import numpy as np
import pytest
from benchmarks.l2l_compare import refine_planes_scene_joint, scene_inflation_factor

from inspect_cli.calibrate import planes
from inspect_cli.geometry import invert, make_T, perturb, pose_error, rot_axis_angle

T_W_A = make_T(rot_axis_angle([0, 1.0, 0], np.radians(20)), [0.4, 0.0, 2.9])
"""Sensor a (the boom LiDAR's place) in the world (ground z = 0)."""
T_W_B = make_T(rot_axis_angle([0.1, 1.0, 0], np.radians(8)), [-0.5, 0.3, 2.2])
OFFSETS_M = (0.02, -0.015)
"""Range offsets the two sensors add to every range."""


def _rays(n_el: int, n_az: int, el_deg: tuple[float, float]) -> np.ndarray:
    el = np.radians(np.linspace(*el_deg, n_el))[:, None]
    az = np.radians(np.linspace(-180, 180, n_az, endpoint=False))[None, :]
    return np.stack(
        [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], -1
    ).reshape(-1, 3)


def _ground_scan(T_w_s: np.ndarray, off: float, sigma: float, rng) -> np.ndarray:
    """Sensor-frame points of the rays meeting the ground z = 0 within 15 m (measured ranges)."""
    u = _rays(32, 720, (-40.0, -8.0))
    uw = u @ T_w_s[:3, :3].T
    o = T_w_s[:3, 3]
    with np.errstate(divide="ignore"):
        s = -o[2] / uw[:, 2]
    ok = (s > 0) & (s < 15.0)
    r = s[ok] + off + (rng.normal(0, sigma, ok.sum()) if sigma > 0 else 0.0)
    return u[ok] * r[:, None]


def _board_points(T_s_board: np.ndarray, off: float, sigma: float, rng) -> np.ndarray:
    """Points of a LiDAR's rays on a 1.0 x 0.76 m board (noise and offset along each ray)."""
    u, v = np.meshgrid(np.linspace(0, 1.0, 24), np.linspace(0, 0.76, 18))
    q = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], axis=1)
    p = q @ T_s_board[:3, :3].T + T_s_board[:3, 3]
    r = np.linalg.norm(p, axis=1, keepdims=True)
    return p * (r + off + (rng.normal(0, sigma, r.shape) if sigma > 0 else 0.0)) / r


def _unbias(P, o):
    """Points with a range offset ``o`` removed (true range = measured - o)."""
    return P * (1 - o / np.linalg.norm(P, axis=1, keepdims=True))


def _capture(n_boards: int, sigma: float, seed: int):
    """Board points per board in both sensors, the ground scans, and the true ``T_b_a``."""
    rng = np.random.default_rng(seed)
    pa, pb = [], []
    for _ in range(n_boards):
        c = np.array([rng.uniform(2.0, 5.0), rng.uniform(-1.5, 1.5), rng.uniform(0.6, 1.6)])
        ax = rng.normal(size=3)
        R = rot_axis_angle(ax, np.radians(rng.uniform(0, 35))) @ rot_axis_angle([0, 1.0, 0], np.radians(-90))
        T_w_board = make_T(R, c - R @ np.array([0.5, 0.38, 0.0]))
        pa.append(_board_points(invert(T_W_A) @ T_w_board, OFFSETS_M[0], sigma, rng))
        pb.append(_board_points(invert(T_W_B) @ T_w_board, OFFSETS_M[1], sigma, rng))
    sa = _ground_scan(T_W_A, OFFSETS_M[0], sigma, rng)
    sb = _ground_scan(T_W_B, OFFSETS_M[1], sigma, rng)
    return pa, pb, sa, sb, invert(T_W_B) @ T_W_A


def test_joint_noise_free_recovers_truth_with_offsets():
    pa, pb, sa, sb, T_b_a = _capture(10, 0.0, 3)
    T0 = perturb(T_b_a, 1.0, 0.05, np.random.default_rng(4))
    r = refine_planes_scene_joint(pa, pb, sa, sb, T0, 0.03, estimate_offsets=True)
    er, et = pose_error(r.T, T_b_a)
    assert er < 1e-3 and et < 1e-4, (er, et)
    assert np.abs(r.offsets_m - OFFSETS_M).max() < 1e-4, r.offsets_m
    assert r.covariance.shape == (6, 6) and r.scene_pairs > 1000


def test_joint_noise_free_fixed_offsets():
    """Offsets already removed from the points, not estimated: the same truth."""
    pa, pb, sa, sb, T_b_a = _capture(8, 0.0, 5)
    pa = [_unbias(p, OFFSETS_M[0]) for p in pa]
    pb = [_unbias(p, OFFSETS_M[1]) for p in pb]
    T0 = perturb(T_b_a, 1.0, 0.05, np.random.default_rng(6))
    r = refine_planes_scene_joint(
        pa, pb, _unbias(sa, OFFSETS_M[0]), _unbias(sb, OFFSETS_M[1]), T0, 0.03, scene_inflation=4.0
    )
    er, et = pose_error(r.T, T_b_a)
    assert er < 1e-3 and et < 1e-4, (er, et)
    assert r.scene_inflation == 4.0


def test_inflation_factor_counts_shared_residuals():
    """Residuals equal within a cell inflate the variance by the cell's size; independent ones by ~1."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 10, (4000, 3))
    # Jacobian rows that vary smoothly in space (as a rigid motion's do), so a cell's rows add up coherently.
    J = np.concatenate([np.ones((4000, 1)), pts / 10.0], axis=1)
    k_iid, rank = scene_inflation_factor(J, rng.normal(size=4000), pts, 1.0)
    assert rank == 4 and 0.7 < k_iid < 1.3
    cell = np.floor(pts / 2.5).astype(int)  # 64 cells of ~62 residuals sharing one value
    _, c = np.unique(cell, axis=0, return_inverse=True)
    r = rng.normal(size=c.max() + 1)[c.ravel()]
    k_cor, _ = scene_inflation_factor(J, r, pts, 2.5)
    assert 30 < k_cor < 100, k_cor


@pytest.mark.slow
def test_joint_with_noise_no_worse_than_planes():
    """3 cm range noise, offsets known (as l2c hands them over): joint error within 2 sigma of the planes-only one.

    Offsets are not estimated here: with noisy scans the point-to-plane scene residuals pull the offsets
    by several cm (measured in this setting: +4.6 / +5.8 cm; on the simulated captures +1.8 / +3.5 cm),
    so l2c uses the ICP form with its own offsets only (docs/calibration.md).
    """
    pa, pb, sa, sb, T_b_a = _capture(16, 0.03, 7)
    pa = [_unbias(p, OFFSETS_M[0]) for p in pa]
    pb = [_unbias(p, OFFSETS_M[1]) for p in pb]
    sa, sb = _unbias(sa, OFFSETS_M[0]), _unbias(sb, OFFSETS_M[1])
    T0 = perturb(T_b_a, 1.0, 0.05, np.random.default_rng(8))
    Tp, Cp, *_ = planes.refine_planes_joint(pa, pb, T0, 0.03)
    r = refine_planes_scene_joint(pa, pb, sa, sb, T0, 0.03)
    ep, ej = pose_error(Tp, T_b_a), pose_error(r.T, T_b_a)
    s_rot = np.degrees(np.sqrt(np.trace(Cp[:3, :3])))
    s_tr = np.sqrt(np.trace(Cp[3:, 3:]))
    assert ej[0] <= ep[0] + 2 * s_rot, (ej, ep, s_rot)
    assert ej[1] <= ep[1] + 2 * s_tr, (ej, ep, s_tr)
    assert r.scene_inflation >= 1.0 and r.scene_pairs > 1000


@pytest.mark.slow
def test_sparse_solver_matches_scipy():
    """The sparse reweighted Gauss-Newton (the scene-plane problems of 10^5 points) finds scipy's soft-L1
    minimum: same transform, offsets and covariance on noisy data, the truth on noise-free data."""
    pa, pb, _, _, T_b_a = _capture(6, 0.03, 11)
    T0 = perturb(T_b_a, 1.0, 0.05, np.random.default_rng(12))
    A = planes.refine_planes_joint(pa, pb, T0, 0.03, estimate_offsets=True)
    B = planes.refine_planes_joint(pa, pb, T0, 0.03, estimate_offsets=True, sparse=True)
    er, et = pose_error(A[0], B[0])
    assert er < 1e-4 and et < 1e-5, (er, et)
    assert np.abs(A[2] - B[2]).max() < 1e-5
    assert np.allclose(A[1], B[1], rtol=1e-3, atol=1e-12)
    pa, pb, _, _, T_b_a = _capture(6, 0.0, 13)
    T, _, off, _ = planes.refine_planes_joint(pa, pb, T0, 0.03, estimate_offsets=True, sparse=True)
    er, et = pose_error(T, T_b_a)
    assert er < 1e-3 and et < 1e-4 and np.abs(off - OFFSETS_M).max() < 1e-4, (er, et, off)
