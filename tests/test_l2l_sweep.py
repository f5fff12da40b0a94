"""The boom sweep's per-step switch from ICP to the scene's planes (``sweep.scene_transform_steps``).

Each step takes the transform of its scene's planar patches (range residuals, one plane per patch) when
they pin it (normals spanning 3D, 1-sigma under ``scene_transform_max_sigma_deg`` / ``_m``, within
``max_icp_jump`` of ICP's result), else keeps ICP's. Synthetic scans of two LiDARs (32 beams, 3 cm range
noise along the rays): a scene with a wall and a turned box besides the ground pins the transform, the
ground alone does not.
"""

from __future__ import annotations

import numpy as np
import pytest

from inspect_cli.calibrate import l2l, patches, sweep
from inspect_cli.geometry import invert, make_T, perturb, pose_error, rot_axis_angle
from inspect_cli.rig import Lidar
from inspect_cli.simulate.sensors import RayScene, box_mesh, simulate_scan

SIGMA_M = 0.03
T_W_A = make_T(rot_axis_angle([0, 1.0, 0], np.radians(10)), [0.4, 0.0, 2.9])
T_W_B = make_T(rot_axis_angle([0.1, 1.0, 0], np.radians(35)), [2.5, -0.3, 4.2])
T_B_A = invert(T_W_B) @ T_W_A


def _scans(structures: bool, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Both LiDARs' scans (own frames, no range offset) of the ground, with or without a wall and a box."""
    scene = RayScene()
    scene.add(
        np.array([[-30, -30, 0.0], [30, -30, 0], [30, 30, 0], [-30, 30, 0]]),
        np.array([[0, 1, 2], [0, 2, 3]]),
        0,
    )
    if structures:
        # A wall 9 m ahead facing the sensors, turned 6 deg, and a box turned 35 deg to one side: normals
        # up, forward and sideways (the calibration site's wall and container, smaller).
        scene.add(
            *box_mesh(
                make_T(rot_axis_angle([0, 0, 1.0], np.radians(6)), (9.5, 0, 1.5)), (0, 0, 0), (0.2, 5, 1.5)
            ),
            3,
        )
        scene.add(
            *box_mesh(
                make_T(rot_axis_angle([0, 0, 1.0], np.radians(35)), (6.5, -2.5, 0.9)),
                (0, 0, 0),
                (0.8, 1.2, 0.9),
            ),
            3,
        )
    rng = np.random.default_rng(seed)
    P = []
    for T_w in (T_W_A, T_W_B):
        d = simulate_scan(scene, Lidar("l", beams=32, azimuth_samples=720, range_sigma_m=SIGMA_M), T_w, rng)
        P.append(np.stack([d["x"], d["y"], d["z"]], axis=1))
    return P[0], P[1]


def _icp_step(T: np.ndarray) -> sweep.StepResult:
    """A sweep step as ICP left it (its transform ``T``; the other fields are not used by the switch)."""
    return sweep.StepResult(0, 20.0, None, T, np.eye(6) * 1e-8, 3, 0.03, 0.9, "previous")


@pytest.fixture(scope="module")
def icp_T() -> np.ndarray:
    """ICP's result, 0.3 deg / 3 cm off the truth (the tiny preset's ICP is 0.1-1.4 deg / 1.5-4 cm off)."""
    return perturb(T_B_A, 0.3, 0.03, np.random.default_rng(5))


def test_pinned_step_takes_scene_planes(icp_T):
    scans = {0: _scans(True, 1)}
    out = sweep.scene_transform_steps([_icp_step(icp_T)], scans, l2l.L2LConfig(), SIGMA_M)
    s = out[0]
    assert s.init == "previous+scene-planes"
    er, et = pose_error(s.T, T_B_A)
    s_rot = np.degrees(np.sqrt(np.trace(s.covariance[:3, :3])))
    s_tr = np.sqrt(np.trace(s.covariance[3:, 3:]))
    # The reported 1-sigma is the switch's own measure of a pinned step: within its bounds, and honest.
    assert s_rot <= l2l.L2LConfig().scene_transform_max_sigma_deg
    assert s_tr <= l2l.L2LConfig().scene_transform_max_sigma_m
    assert er < 3 * s_rot and et < 3 * s_tr, (er, et, s_rot, s_tr)
    eicp = pose_error(icp_T, T_B_A)
    assert er < 0.5 * eicp[0] and et < 0.5 * eicp[1], (er, et, eicp)


def test_sigma_bounds_keep_icp(icp_T):
    """The same pinned scene, with bounds below its 1-sigma: ICP is kept, untouched."""
    cfg = l2l.L2LConfig(scene_transform_max_sigma_deg=1e-4, scene_transform_max_sigma_m=1e-5)
    s = sweep.scene_transform_steps([_icp_step(icp_T)], {0: _scans(True, 1)}, cfg, SIGMA_M)[0]
    assert s.init == "previous" and np.array_equal(s.T, icp_T)


def test_ground_only_keeps_icp(icp_T):
    """The ground alone fixes tilt and height, not yaw and horizontal translation: ICP is kept."""
    Pa, Pb = _scans(False, 2)
    assert patches.refine_scene_planes(Pa, Pb, icp_T, l2l.L2LConfig(), SIGMA_M) is None
    s = sweep.scene_transform_steps([_icp_step(icp_T)], {0: (Pa, Pb)}, l2l.L2LConfig(), SIGMA_M)[0]
    assert s.init == "previous" and np.array_equal(s.T, icp_T)
