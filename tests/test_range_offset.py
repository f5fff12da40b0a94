"""The LiDAR range offset kept by l2c and l2l: the MAP estimate under the spec's prior (issue 18).

Synthetic board captures (no simulator run): a LiDAR's rays on boards the camera sees, range noise along
the rays, and a per-pose error of the camera's board plane (PnP's depth error), which the points of a
pose share. That shared error is what makes a free range offset harmful on a capture that does not
separate it from the translation along the viewing direction.
"""

from __future__ import annotations

import numpy as np
import pytest

from inspect_cli.calibrate import board_fit
from inspect_cli.calibrate.l2c import offset_decision
from inspect_cli.calibrate.range_offset import OffsetPrior, map_offset
from inspect_cli.geometry import invert, make_T, rot_axis_angle

T_CAM_LIDAR = make_T(rot_axis_angle([0.2, 1.0, 0.1], np.radians(95)), [0.12, -0.4, 0.05])
SIGMA_M = 0.03
"""Range noise (the simulator's and the tiny rig's)."""
PLANE_SIGMA_M = 0.01
"""1-sigma of each pose's camera plane along its normal (PnP depth error of a board at 3 m)."""


def _poses(rng, n, dist_m, lateral_m, tilt_deg):
    """``T_cam_board`` of ``n`` boards centred at ``dist_m`` ahead, ``lateral_m`` across, tilted."""
    out = []
    for _ in range(n):
        c = np.array(
            [
                rng.uniform(-lateral_m, lateral_m),
                rng.uniform(-lateral_m, lateral_m) * 0.6,
                rng.uniform(*dist_m),
            ]
        )
        ax = rng.normal(size=3)
        ax[2] = 0
        R = rot_axis_angle(ax, np.radians(rng.uniform(*tilt_deg)))
        out.append(make_T(R, c - R @ np.array([0.4, 0.2, 0.0])))
    return out


def _capture(rng, poses, offset_m, plane_sigma_m, rays=(12, 10)):
    """PoseObs of every board: ``rays`` on it, range noise, the sensor's offset added, the camera plane off."""
    u, v = np.meshgrid(np.linspace(0.0, 0.8, rays[0]), np.linspace(0.0, 0.4, rays[1]))
    q = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], axis=1)
    T_l_c = invert(T_CAM_LIDAR)
    obs = []
    for i, T in enumerate(poses):
        p = (q @ T[:3, :3].T + T[:3, 3]) @ T_l_c[:3, :3].T + T_l_c[:3, 3]
        r = np.linalg.norm(p, axis=1, keepdims=True)
        p = p * (r + offset_m + rng.normal(0, SIGMA_M, r.shape)) / r
        n = T[:3, 2]
        obs.append(board_fit.PoseObs(str(i), n, float(n @ T[:3, 3]) + rng.normal(0, plane_sigma_m), T, p))
    return obs


def _solve(obs, prior):
    """l2c's solve of one pair from the truth (selection passes aside): free fit, jackknife, decision."""
    free = board_fit.solve_planes(obs, T_CAM_LIDAR, SIGMA_M, True, prior.offset_m)
    free = board_fit.jackknife_covariance(obs, free, SIGMA_M, True)
    kept, report = offset_decision(obs, free, SIGMA_M, prior)
    without = board_fit.solve_planes(obs, free.T_cam_lidar, SIGMA_M, False, prior.offset_m)
    return free, kept, without, report


def _t_err_m(sol):
    return float(np.linalg.norm(sol.T_cam_lidar[:3, 3] - T_CAM_LIDAR[:3, 3]))


def test_map_offset_weights():
    prior = OffsetPrior(0.01, 0.02)
    assert map_offset(0.05, 0.0, prior).offset_m == pytest.approx(0.05)
    assert map_offset(0.05, np.inf, prior).offset_m == 0.01
    m = map_offset(0.05, 0.02, prior)
    assert m.offset_m == pytest.approx(0.03) and m.weight == pytest.approx(0.5)
    assert m.sigma_m == pytest.approx(0.02 / np.sqrt(2))


def test_l2c_offset_not_determined_kept_result_not_worse_than_without():
    """Boards all 2.8-3.2 m straight ahead: the offset trades against the translation along the view.

    The true offset is the spec's (0), so the fit without the offset is the right model and the free
    offset adds only its error (each pose's 1 cm camera-plane error moves it). Over 4 captures (8 poses, 192 rays each) the
    extrinsic kept must be within 5 % of the fit without the offset in RMS translation error; along the
    viewing direction (camera z), where the trade happens, the free fit (what l2c kept before) is more
    than twice as far off as the fit without (asserted too, so the capture is a real test) and the kept
    one within 25 % of it (measured 1.6 against 1.5 cm; the free fit 3.2 cm; the MAP keeps ~20 % of
    the free estimate). The reported decision names both fits.
    """
    rng = np.random.default_rng(3)
    prior = OffsetPrior(0.0, 0.02)
    err: dict[str, list] = {"free": [], "kept": [], "without": []}
    weights = []
    for _ in range(4):
        obs = _capture(rng, _poses(rng, 8, (2.8, 3.2), 0.3, (15, 35)), 0.0, PLANE_SIGMA_M, rays=(16, 12))
        free, kept, without, report = _solve(obs, prior)
        for k, sol in (("free", free), ("kept", kept), ("without", without)):
            err[k].append(sol.T_cam_lidar[:3, 3] - T_CAM_LIDAR[:3, 3])
        weights.append(report["kept"]["weight"])
        assert report["without_offset"]["rms_m"] == pytest.approx(without.rms_m)
        assert report["with_offset"]["offset_m"] == free.range_offset_m
        assert kept.range_offset_m == report["kept"]["offset_m"]
    rms = {k: float(np.sqrt(np.mean(np.sum(np.square(v), axis=1)))) for k, v in err.items()}
    rms_z = {k: float(np.sqrt(np.mean(np.square(np.array(v)[:, 2])))) for k, v in err.items()}
    assert rms_z["free"] > 2 * rms_z["without"], rms_z
    assert rms["kept"] < 1.05 * rms["without"], (rms, weights)
    assert rms_z["kept"] < 1.25 * rms_z["without"], rms_z
    assert max(weights) < 0.5, weights


def test_l2c_offset_determined_is_recovered():
    """Boards from 1.5 to 6 m across the view, a true offset of 2.5 cm (the spec says 0 +- 2 cm).

    No camera-plane error, so the range noise alone limits the offset: 10 poses x 720 points at 3 cm
    (over noise draws of this capture the free estimate scatters by ~0.15 cm; l2c's reported 1-sigma,
    the larger of the sandwich and the jackknife, is 1-4x that). The capture must pin it (reported
    1-sigma under half the spec's, so the MAP keeps > 80 % of the estimate), the offset kept is within
    3 of its reported 1-sigma of the truth, and that 1-sigma is at least what the N independent ranges
    give their average (sigma / sqrt(N)), so it is no fiction.
    """
    rng = np.random.default_rng(5)
    obs = _capture(rng, _poses(rng, 10, (1.5, 6.0), 1.2, (10, 45)), 0.025, 0.0, rays=(30, 24))
    free, kept, _, report = _solve(obs, OffsetPrior(0.0, 0.02))
    n = sum(len(o.points_lidar) for o in obs)
    assert free.range_offset_sigma_m < 0.01, report
    assert kept.range_offset_sigma_m >= SIGMA_M / np.sqrt(n)
    assert abs(kept.range_offset_m - 0.025) < 3 * kept.range_offset_sigma_m, report
    assert report["kept"]["weight"] > 0.8
    assert _t_err_m(kept) < _t_err_m(board_fit.solve_planes(obs, T_CAM_LIDAR, SIGMA_M, False, 0.0))


def test_l2l_sweep_offsets_follow_the_same_rule():
    """l2l keeps the MAP of the sweep's range offsets under a prior at the rig's (l2c's) values.

    Formerly a hard threshold: both 1-sigma under 4 mm replaced the rig's offsets wholesale, else neither
    moved. The sweep's estimate for the boom LiDAR (+1 cm +- 3 mm) beside l2c's 1 mm posterior must move
    it by only ~10 % of that; the cabin LiDAR's (-1 cm +- 5 mm) beside a 2 cm spec by ~94 %.
    """
    from inspect_cli.calibrate import l2l

    cfg = l2l.L2LConfig(range_offset_prior_sigma_by_lidar_m=(("lidar_boom", 0.001),))
    kept, whys = l2l.kept_sweep_offsets(
        {"lidar_boom": 0.02, "lidar_cabin": -0.015}, [0.01, -0.01], [0.003, 0.005], cfg
    )
    assert kept[0].offset_m == pytest.approx(0.02 + 0.01 * 0.001**2 / (0.001**2 + 0.003**2))
    assert kept[1].offset_m == pytest.approx(-0.015 - 0.01 * 0.02**2 / (0.02**2 + 0.005**2))
    assert kept[0].sigma_m < 0.001 and kept[1].sigma_m < 0.005
    assert (
        whys[0].startswith("lidar_boom: range offset 3.00 +- 0.30 cm")
        and "the rig's 2.00 +- 0.10 cm" in whys[0]
    )


def test_cli_l2c_range_offset_sigma_checked_first(tmp_path):
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    args = ["calibrate", "l2c", str(tmp_path / "none"), "--rig", str(tmp_path / "rig.yaml")]
    r = CliRunner().invoke(app, [*args, "--offset-sigma", "-0.01"])
    assert r.exit_code == 1 and "--offset-sigma -0.01 must be finite and >= 0" in r.output, r.output
    assert "Traceback" not in r.output
