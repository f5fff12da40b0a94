"""Noise-free and degenerate inputs for the l2c, l2l and s2v solvers (no data, fast).

Noise-free inputs must give the truth to 1e-3 deg and 0.1 mm (issue 6); the tolerances below are that.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from inspect_cli.calibrate import board_fit, board_planes, l2l, patches, planes, registration, s2v, sweep
from inspect_cli.calibrate.board import Board
from inspect_cli.errors import CalibrationError
from inspect_cli.geometry import invert, make_T, perturb, pose_error, rot_axis_angle, rotvec
from inspect_cli.kinematics import T_vehicle_sensor, joints_from_readings
from inspect_cli.simulate.rigs import nominal_rig, true_rig

BOARD = Board("b", 9, 6, 0.08, 1.0, 0.76, (0.18, 0.18))


def _board_poses(rng, n, spread_deg=35.0):
    """T_cam_board facing the camera at 2-4 m with tilts about random in-plane axes."""
    out = []
    for _ in range(n):
        c = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.5, 0.5), rng.uniform(2, 4)])
        ax = rng.normal(size=3)
        ax[2] = 0
        R = rot_axis_angle(ax, np.radians(rng.uniform(10, spread_deg)))
        out.append(make_T(R, c - R @ BOARD.backing_center_m()))
    return out


def _obs(T_cam_board, T_cam_lidar, offset_m=0.0):
    u, v = np.meshgrid(np.linspace(-0.1, 0.9, 25), np.linspace(-0.1, 0.5, 20))
    q = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], axis=1)
    out = []
    for i, T in enumerate(T_cam_board):
        p_cam = q @ T[:3, :3].T + T[:3, 3]
        T_l_c = invert(T_cam_lidar)
        p_l = p_cam @ T_l_c[:3, :3].T + T_l_c[:3, 3]
        r = np.linalg.norm(p_l, axis=1, keepdims=True)
        p_meas = p_l * (r + offset_m) / r  # the sensor adds the offset to every range
        n = T[:3, 2]
        out.append(board_fit.PoseObs(str(i), n, float(n @ T[:3, 3]), T, p_meas))
    return out


def test_l2c_noise_free_recovers_truth():
    rng = np.random.default_rng(0)
    T_true = make_T(rot_axis_angle([0.2, 1.0, 0.1], np.radians(95)), [0.12, -0.4, 0.05])
    obs = _obs(_board_poses(rng, 8), T_true, offset_m=0.03)
    T0 = perturb(T_true, 1.5, 0.06, rng)
    sol = board_fit.solve_planes(obs, T0, 0.02, estimate_offset=True, offset0_m=0.0)
    er, et = pose_error(sol.T_cam_lidar, T_true)
    assert er < 1e-3 and et < 1e-4
    assert abs(sol.range_offset_m - 0.03) < 1e-4
    assert sol.rms_m < 1e-6


def _ray_board_points(T_l_board, rays_per_axis=(30, 24), sigma_m=0.0, rng=None):
    """Points of a LiDAR's rays on a board (range noise along each ray, as a real LiDAR has it)."""
    u, v = np.meshgrid(np.linspace(-0.1, 0.9, rays_per_axis[0]), np.linspace(-0.1, 0.5, rays_per_axis[1]))
    q = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], axis=1)
    p = q @ T_l_board[:3, :3].T + T_l_board[:3, 3]
    if sigma_m > 0:
        r = np.linalg.norm(p, axis=1, keepdims=True)
        p = p * (r + rng.normal(0, sigma_m, r.shape)) / r
    return p


def test_l2c_range_residual_unbiased():
    """Range noise along the rays at oblique incidence: the solution's mean over noise draws is the truth.

    The LiDAR sits 2 m beside the camera, so it sees the boards at up to ~80 deg incidence. The former
    point-to-plane cost (the noisy point inside its Jacobian: errors in variables) came out 0.16 deg off
    on average here; the range residual 0.02 deg. 8 draws of 16 boards x 720 points at 3 cm: the mean's
    standard error is ~0.025 deg, so 0.08 deg is a ~3-sigma bound that the biased solver fails.
    """
    rng = np.random.default_rng(11)
    T_true = make_T(rot_axis_angle([0.2, 1.0, 0.1], np.radians(95)), [2.0, 0.3, 0.5])
    boards = [(T, invert(T_true) @ T) for T in _board_poses(rng, 16, spread_deg=45.0)]
    errs = []
    for _ in range(8):
        obs = []
        for i, (T, T_lb) in enumerate(boards):
            n = T[:3, 2]
            pts = _ray_board_points(T_lb, sigma_m=0.03, rng=rng)
            obs.append(board_fit.PoseObs(str(i), n, float(n @ T[:3, 3]), T, pts))
        sol = board_fit.solve_planes(obs, T_true, 0.03, estimate_offset=False)
        errs.append(rotvec(sol.T_cam_lidar[:3, :3] @ T_true[:3, :3].T))
    assert np.degrees(np.linalg.norm(np.mean(errs, axis=0))) < 0.08


def test_board_planes_l2l_noise_free():
    rng = np.random.default_rng(12)
    T_b_a = make_T(rot_axis_angle([0.3, -1.0, 0.4], np.radians(40)), [0.8, 2.1, -1.4])
    pa, pb = [], []
    for T in _board_poses(rng, 10, spread_deg=45.0):  # boards in frame a
        pa.append(_ray_board_points(T))
        pb.append(_ray_board_points(T_b_a @ T, rays_per_axis=(12, 9)))
    T0 = perturb(T_b_a, 2.0, 0.1, rng)
    Te, cov = board_planes.refine_board_planes(pa, pb, T0, 0.03)
    er, et = pose_error(Te, T_b_a)
    assert er < 1e-3 and et < 1e-4
    assert cov.shape == (6, 6)


def test_planes_joint_offsets_noise_free():
    """Transform, planes and both LiDARs' range offsets from patches seen at different incidences."""
    rng = np.random.default_rng(13)
    T_b_a = make_T(rot_axis_angle([0.3, -1.0, 0.4], np.radians(40)), [0.8, 2.1, -1.4])
    pa, pb = [], []
    for T in _board_poses(rng, 10, spread_deg=45.0):
        for P, T_s, off in ((pa, T, 0.02), (pb, T_b_a @ T, -0.015)):
            p = _ray_board_points(T_s, rays_per_axis=(15, 12))
            P.append(p * (1 + off / np.linalg.norm(p, axis=1, keepdims=True)))
    T0 = perturb(T_b_a, 2.0, 0.1, rng)
    Te, cov, off, off_sigma = planes.refine_planes_joint(pa, pb, T0, 0.03, estimate_offsets=True)
    er, et = pose_error(Te, T_b_a)
    assert er < 1e-3 and et < 1e-4
    assert np.abs(off - [0.02, -0.015]).max() < 1e-4
    assert cov.shape == (6, 6) and off_sigma.shape == (2,)


def test_s2v_takes_l2l_range_offsets():
    """When l2l re-estimated the range offsets (and registered with them), the s2v rig carries them."""
    truth = true_rig(np.random.default_rng(6))
    m = np.linspace(0, 40, 6)
    res = _l2l_result(truth, m)
    lids = {n: replace(lid, range_offset_m=0.01 * (k + 1)) for k, (n, lid) in enumerate(truth.lidars.items())}
    res = replace(res, rig=replace(truth, lidars=lids), extra={"range_offsets": {"applied": True}})
    out = s2v.run(res, truth, _ground(truth))
    assert {n: lid.range_offset_m for n, lid in out.rig.lidars.items()} == {
        n: lid.range_offset_m for n, lid in lids.items()
    }
    not_applied = replace(res, extra={"range_offsets": {"applied": False}})
    out = s2v.run(not_applied, truth, _ground(truth))
    assert out.rig.lidars == truth.lidars


def test_l2c_too_few_or_parallel_poses():
    with pytest.raises(CalibrationError, match="need >= 3"):
        board_fit.check_normals(np.array([[0, 0, 1.0], [0, 0.1, 1]]), 15, "l2c left-lidar_boom")
    n = np.array([[0, 0.01, 1.0], [0.01, 0, 1], [0, -0.01, 1], [-0.01, 0, 1]])
    with pytest.raises(CalibrationError, match="tilted 20-40 degrees"):
        board_fit.check_normals(n / np.linalg.norm(n, axis=1, keepdims=True), 15, "l2c")
    rng = np.random.default_rng(1)
    good = np.array([T[:3, 2] for T in _board_poses(rng, 10)])
    assert board_fit.check_normals(good, 15, "l2c") < 15


def test_l2l_planes_closed_form_exact():
    rng = np.random.default_rng(2)
    T = make_T(rot_axis_angle(rng.normal(size=3), 0.7), [1.0, -2.0, 0.5])
    normals = rng.normal(size=(6, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    d_s = rng.uniform(-5, -1, 6)
    pairs = []
    for n_s, d in zip(normals, d_s, strict=True):
        n_t = T[:3, :3] @ n_s
        d_t = d + n_t @ T[:3, 3]
        c = n_s * d
        pairs.append(
            (planes.Patch(n_s, d, c, 100, 1.0), planes.Patch(n_t, d_t, T[:3, :3] @ c + T[:3, 3], 100, 1.0))
        )
    Te, cond = planes.solve_plane_pairs(pairs)
    er, et = pose_error(Te, T)
    assert er < 1e-5 and et < 1e-9 and cond < 10  # arccos resolves ~1e-6 deg


def _sweep(rig, readings_deg):
    T = []
    for m in readings_deg:
        j = joints_from_readings(rig, 0, m, 0, 0)
        T.append(
            invert(T_vehicle_sensor(rig, j, "lidar_cabin")[0]) @ T_vehicle_sensor(rig, j, "lidar_boom")[0]
        )
    return np.array(T)


def test_s2v_noise_free_axis_and_rl():
    rig = true_rig(np.random.default_rng(3))
    m = np.linspace(0, 40, 7)
    a, q, C, d, cov, rr, rt, _ = s2v.fit_axis(_sweep(rig, m), m, s2v.S2VConfig())
    R_c_lc = rig.T("T_cabin_lidar_cabin")
    a_true = R_c_lc[:3, :3].T @ np.array(rig.boom_joint.axis_direction_cabin)
    assert np.degrees(np.arccos(min(1.0, a @ a_true))) < 1e-3
    q_true = invert(R_c_lc) @ np.append(rig.boom_joint.axis_point_cabin_m, 1.0)
    v = q - q_true[:3]
    assert np.linalg.norm(v - (v @ a_true) * a_true) < 1e-4
    assert np.abs(d).max() < 1e-3 and rt < 1e-4


def _l2l_result(rig, m):
    steps = tuple(
        sweep.StepResult(k, float(mk), None, T, np.eye(6) * 1e-8, 0, 0.0, 1.0, "rig")
        for k, (mk, T) in enumerate(zip(m, _sweep(rig, m), strict=True))
    )
    return l2l.L2LResult(steps, (), rig, None, None)


def _ground(rig):
    """Noise-free level ground seen by the cabin LiDAR: a grid of points z = 0 in the cabin frame."""
    x, y = np.meshgrid(np.linspace(-10, 15, 80), np.linspace(-10, 10, 60))
    p = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    T = invert(rig.T("T_cabin_lidar_cabin"))
    return p @ T[:3, :3].T + T[:3, 3]


def test_s2v_run_noise_free_relative_poses():
    truth = true_rig(np.random.default_rng(4))
    nom = nominal_rig()
    # Start from CAD except the camera-LiDAR mount (l2c's output), as in `calibrate all`.
    from inspect_cli.rig import Transform

    T_l_lb = invert(truth.T("T_boom_left")) @ truth.T("T_boom_lidar_boom")
    start = nom.with_transform(Transform("T_left_lidar_boom", T_l_lb, source="l2c"))
    m = np.linspace(0, 40, 6) - truth.boom_joint.imu_offset_deg
    res = s2v.run(_l2l_result(truth, m), start, _ground(truth))
    assert not res.warnings
    for reading in (0.0, 25.0):
        jt = joints_from_readings(truth, 0, reading, 0, 0)
        je = joints_from_readings(res.rig, 0, reading, 0, 0)
        for s in ("lidar_boom", "left"):
            Te = invert(T_vehicle_sensor(res.rig, je, "lidar_cabin")[0]) @ T_vehicle_sensor(res.rig, je, s)[0]
            Tt = invert(T_vehicle_sensor(truth, jt, "lidar_cabin")[0]) @ T_vehicle_sensor(truth, jt, s)[0]
            er, et = pose_error(Te, Tt)
            assert er < 1e-3 and et < 1e-4, (s, reading, er, et)
    # Gauge-free: the cabin LiDAR's height and the axis tilt from the ground are exact.
    assert abs(res.rig.T("T_cabin_lidar_cabin")[2, 3] - truth.T("T_cabin_lidar_cabin")[2, 3]) < 1e-4
    assert abs(res.rig.boom_joint.axis_direction_cabin[2] - truth.boom_joint.axis_direction_cabin[2]) < 1e-5


def test_s2v_warns_on_short_boom_range():
    truth = true_rig(np.random.default_rng(5))
    m = np.linspace(0, 20, 5)
    res = s2v.run(_l2l_result(truth, m), truth, _ground(truth))
    assert any("30" in w for w in res.warnings)
    with pytest.raises(CalibrationError, match="need >= 3"):
        s2v.run(_l2l_result(truth, m[:2]), truth, _ground(truth))


def _scene_scans(offsets_m=(0.02, -0.015), sigma_m=0.0, seed=0):
    """Noise-free scans of a sweep-like scene (ground and boxes) by two LiDARs with range offsets."""
    from inspect_cli.rig import Lidar
    from inspect_cli.simulate.sensors import RayScene, box_mesh, simulate_scan

    scene = RayScene()
    scene.add(
        np.array([[-30, -30, 0.0], [30, -30, 0], [30, 30, 0], [-30, 30, 0]]),
        np.array([[0, 1, 2], [0, 2, 3]]),
        0,
    )
    for c, h, yaw in (
        ((6.0, 0.6, 0.5), (0.5, 0.6, 0.5), 25.0),
        ((8.0, -1.3, 0.75), (0.6, 0.4, 0.75), -20.0),
        ((5.2, -1.6, 0.35), (0.4, 0.4, 0.35), 40.0),
        ((10.0, 1.6, 1.0), (0.7, 0.5, 1.0), 10.0),
        ((4.0, 1.8, 0.6), (0.5, 0.3, 0.6), -35.0),
    ):
        scene.add(*box_mesh(make_T(rot_axis_angle([0, 0, 1.0], np.radians(yaw)), c), (0, 0, 0), h), 3)
    T_w_a = make_T(rot_axis_angle([0, 1.0, 0], np.radians(10)), [0.4, 0.0, 2.9])
    T_w_b = make_T(rot_axis_angle([0.1, 1.0, 0], np.radians(35)), [2.5, -0.3, 4.2])
    rng = np.random.default_rng(seed)
    P = []
    for T_w, off in zip((T_w_a, T_w_b), offsets_m, strict=True):
        lid = Lidar("l", beams=64, azimuth_samples=1024, range_sigma_m=sigma_m, range_offset_m=off)
        d = simulate_scan(scene, lid, T_w, rng)
        P.append(np.stack([d["x"], d["y"], d["z"]], axis=1))
    return P[0], P[1], invert(T_w_b) @ T_w_a


@pytest.mark.slow
def test_scene_planes_noise_free_with_offsets():
    """The sweep's scene refinement (segmentation, transform, planes and both range offsets) recovers the truth.

    Noise-free scans, so the sigma handed in is small (3 mm): the 3.5-sigma bands then also drop the
    few points of a neighbouring surface that a voxel at an edge mixes into a patch (at the real 3 cm
    they stay and the soft-L1 loss bounds their pull).
    """
    Pa, Pb, T_b_a = _scene_scans()
    T0 = perturb(T_b_a, 0.3, 0.02, np.random.default_rng(1))
    r = patches.refine_scene_planes(Pa, Pb, T0, l2l.L2LConfig(), 0.003, estimate_offsets=True)
    assert r is not None
    T, cov, n_patches, cond, off, _ = r
    er, et = pose_error(T, T_b_a)
    assert er < 1e-3 and et < 1e-4, (er, et)
    assert np.abs(off - [0.02, -0.015]).max() < 1e-4, off
    assert n_patches >= 5 and cond <= l2l.L2LConfig().max_condition


@pytest.mark.slow
def test_register_scene_icp():
    """ICP brings a 0.5 deg / 3 cm start to the truth on a noise-free scene (ground and boxes).

    Not exact: ICP matches 5 cm voxel centroids, which sample the two scans' surfaces differently; the
    bound (0.05 deg / 0.5 cm) is ten times below the start's error.
    """
    Pa, Pb, T_b_a = _scene_scans(offsets_m=(0.0, 0.0))
    T0 = perturb(T_b_a, 0.5, 0.03, np.random.default_rng(2))
    _, T, cov, *_ = registration.register(Pa, Pb, T0, l2l.L2LConfig(), 0.01)
    er, et = pose_error(T, T_b_a)
    assert er < 0.05 and et < 0.005, (er, et)
    assert cov.shape == (6, 6)
