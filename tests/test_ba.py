"""Bundle adjustment against ground truth on synthetic swing sweeps of the simulator's true rig.

Noise put in: 0.3 px Gaussian pixel noise, 3 % gross outliers (8-40 px), initial poses from joint
readings with the paper's errors (swing 2 deg, boom 0.1 deg per reading). Tolerances below are derived
from these figures where the comment says so.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from ba_synthetic import make_problem
from typer.testing import CliRunner

from inspect_cli.errors import InspectError, ParameterError
from inspect_cli.geometry import invert, pose_error
from inspect_cli.kinematics import T_vehicle_sensor, joints_from_readings
from inspect_cli.simulate.rigs import nominal_rig, true_rig
from inspect_cli.survey import ba
from inspect_cli.survey.types import BAProblem, Observations

SWING_SIGMA_DEG = 2.0


@pytest.fixture(scope="module")
def sweep():
    return make_problem(frames=20, points=1500, sigma_px=0.3, outlier_fraction=0.03, seed=0)


@pytest.fixture(scope="module")
def sweep_ba(sweep):
    return ba.bundle_adjust_poses(sweep.problem, ba.BAConfig())


def _relative(T: np.ndarray) -> np.ndarray:
    return invert(T[:-1]) @ T[1:]


# ------------------------------------------------------------------------------------------- priors


def test_pose_prior_covariance_matches_monte_carlo():
    rig = nominal_rig()
    F = 5
    read = np.stack([np.linspace(-30, 30, F), np.full(F, 20.0), np.full(F, 10.0), np.full(F, -100.0)], 1)
    sig = (2.0, 0.1, 0.1, 0.1)
    cov = ba.pose_prior_covariance(rig, read, sig, floor_deg=0.0, floor_m=0.0)
    assert cov.shape == (F, 6, 6)
    assert np.allclose(cov, np.swapaxes(cov, 1, 2))
    rng = np.random.default_rng(0)
    n = 4000
    T0 = T_vehicle_sensor(rig, joints_from_readings(rig, *read.T), "left")
    for f in (0, F - 1):
        r = read[f] + rng.normal(0, sig, (n, 4))
        d = ba.pose_delta(
            T_vehicle_sensor(rig, joints_from_readings(rig, *r.T), "left"), np.broadcast_to(T0[f], (n, 4, 4))
        )
        emp = np.cov(d.T)
        # the yaw variance (swing) to within the 4000-sample error (~2.2 %) plus linearisation
        assert emp[2, 2] == pytest.approx(cov[f, 2, 2], rel=0.08)
        # translation: only the boom's 0.1 deg about its own axis moves the camera centre (a swing error is
        # a pure rotation in this parametrisation, the swing axis passing through the vehicle origin)
        assert np.trace(emp[3:, 3:]) == pytest.approx(np.trace(cov[f, 3:, 3:]), rel=0.1)
    assert np.degrees(np.sqrt(cov[:, 2, 2])) == pytest.approx(2.0, rel=1e-3)


def test_pose_prior_floor_makes_it_regular():
    rig = nominal_rig()
    read = np.array([[0.0, 20.0, 10.0, -100.0]])
    cov = ba.pose_prior_covariance(rig, read, (0.0, 0.0, 0.0, 0.0))
    assert np.allclose(np.diag(cov[0]), [np.radians(0.05) ** 2] * 3 + [0.002**2] * 3)
    assert np.all(np.linalg.eigvalsh(ba.pose_prior_covariance(rig, read)) > 0)


# ------------------------------------------------------------------------------------- triangulation


def test_triangulate_noise_free_is_exact():
    s = make_problem(frames=8, points=300, noise_px=0.0, outlier_fraction=0.0, seed=2)
    p = s.problem
    X, valid = ba.triangulate(p.left, p.right, s.T_true, p.T_right_left, p.obs, len(s.X_true))
    assert valid.mean() > 0.95
    # exact up to the two Newton steps of the undistortion (< 1e-6 px), amplified along the depth
    assert np.abs(X[valid] - s.X_true[valid]).max() < 1e-7


# ------------------------------------------------------------------------------------- step two


def test_refine_points_covariance_is_consistent_and_outliers_rejected():
    s = make_problem(frames=20, points=3000, sigma_px=0.3, outlier_fraction=0.03, seed=1, max_views=6)
    p = s.problem
    X0, _ = ba.triangulate(p.left, p.right, s.T_true, p.T_right_left, p.obs, len(s.X_true))
    X, cov, rms, inlier = ba.refine_points(p.left, p.right, s.T_true, p.T_right_left, p.obs, X0)
    ok = np.isfinite(cov[:, 0, 0])
    assert ok.mean() > 0.95
    e = X[ok] - s.X_true[ok]
    d2 = np.einsum("pi,pij,pj->p", e, np.linalg.inv(cov[ok]), e)
    # chi-square with 3 DoF has median 2.37; the sample median of ~3000 is within a few %
    assert 2.37 / 1.25 < np.median(d2) < 2.37 * 1.25
    # residual RMS per coordinate: sigma * sqrt((2n - 3) / 2n) with n ~ 6 views
    assert 0.3 * 0.8 < rms < 0.3 * 1.05
    # Cauchy loss + 5-sigma gate: the 8-40 px outliers are flagged, the inliers kept
    assert (~inlier[s.outlier]).mean() > 0.97
    assert (~inlier[~s.outlier]).mean() < 0.005


def test_refine_points_is_robust_to_outliers():
    s = make_problem(frames=12, points=800, sigma_px=0.3, outlier_fraction=0.05, seed=4, max_views=6)
    p = s.problem
    X0, _ = ba.triangulate(p.left, p.right, s.T_true, p.T_right_left, p.obs, len(s.X_true))
    hit = np.bincount(p.obs.point[s.outlier], minlength=len(s.X_true)) > 0
    err = {}
    for loss in ("none", "huber", "cauchy"):
        X, cov, _, _ = ba.refine_points(
            p.left, p.right, s.T_true, p.T_right_left, p.obs, X0, ba.PointRefineConfig(loss=loss)
        )
        e = np.linalg.norm(X - s.X_true, axis=1)
        err[loss] = (np.nanmedian(e[hit]), np.nanmedian(e[~hit]))
    # points with a gross outlier among their views: least squares is dragged off; with the outlier gated
    # out such a point keeps 5 of its 6 views (one frame of three seen by one camera only), so it is
    # somewhat less precise than a clean point, but nowhere near the least-squares damage
    assert err["none"][0] > 3 * err["none"][1]
    assert err["cauchy"][0] < 1.6 * err["cauchy"][1]
    assert err["cauchy"][0] < err["huber"][0] < err["none"][0]


def test_step_two_does_not_depend_on_threads_chunks_or_observation_order():
    # Each chunk holds whole points and each point is solved alone: threads, chunk size and the order the
    # observations come in (the survey's are by frame, not by point) change nothing beyond rounding.
    s = make_problem(frames=12, points=800, sigma_px=0.3, outlier_fraction=0.05, seed=4, max_views=6)
    p = s.problem
    args = (p.left, p.right, s.T_true, p.T_right_left)
    X0, v0 = ba.triangulate(*args, p.obs, len(s.X_true), workers=1)
    ref = ba.refine_points(*args, p.obs, X0, ba.PointRefineConfig(workers=1))
    shuffle = np.random.default_rng(0).permutation(len(p.obs))
    o = p.obs.subset(shuffle)
    for workers, chunk in ((1, 500), (2, 10**9), (3, 700)):
        X1, v1 = ba.triangulate(*args, o, len(s.X_true), chunk=chunk, workers=workers)
        assert np.array_equal(v1, v0)
        assert np.allclose(X1[v1], X0[v0], rtol=0, atol=1e-9)
        X, cov, rms, inlier = ba.refine_points(
            *args, o, X1, ba.PointRefineConfig(chunk_observations=chunk, workers=workers)
        )
        assert np.allclose(X, ref[0], rtol=0, atol=1e-9, equal_nan=True)
        assert np.allclose(cov, ref[1], rtol=1e-7, atol=0, equal_nan=True)
        assert abs(rms - ref[2]) < 1e-9
        assert np.array_equal(inlier, ref[3][shuffle])


def test_settled_points_match_full_iteration():
    # Clean points whose first Gauss-Newton step is under settle_m stop there: quadratic convergence puts
    # them within ~0.35 step^2 / m (1.4 um for 2 mm) of where more passes would take them, far inside the
    # 10 um tolerance; their residuals are evaluated where they stop: the same inlier flags and RMS.
    s = make_problem(frames=12, points=1500, sigma_px=0.3, outlier_fraction=0.03, seed=5, max_views=6)
    p = s.problem
    args = (p.left, p.right, s.T_true, p.T_right_left, p.obs)
    X0, _ = ba.triangulate(*args, len(s.X_true))
    Xa, cova, rmsa, inla = ba.refine_points(*args, X0, ba.PointRefineConfig(settle_m=0.0))
    Xb, covb, rmsb, inlb = ba.refine_points(*args, X0, ba.PointRefineConfig(settle_m=2e-3))
    assert np.nanmax(np.abs(Xb - Xa)) < 1e-5
    assert np.array_equal(inla, inlb)
    assert abs(rmsb - rmsa) < 1e-3 * rmsa
    ok = np.isfinite(cova[:, 2, 2])
    assert np.array_equal(ok, np.isfinite(covb[:, 2, 2]))
    assert np.allclose(covb[ok], cova[ok], rtol=1e-2, atol=0)


def test_point_refine_config_is_the_ba_config_of_step_two():
    cfg = ba.BAConfig(loss="huber", loss_scale=1.5, point_iterations=3, point_robust_iterations=2, workers=1)
    p = cfg.point_refine()
    assert (p.loss, p.loss_scale, p.iterations, p.robust_iterations, p.workers) == ("huber", 1.5, 3, 2, 1)
    assert p.tolerance_m == cfg.point_tolerance_m and p.chunk_observations == cfg.chunk_observations
    assert cfg.point_refine(iterations=0).iterations == 0
    with pytest.raises(ParameterError, match="PointRefineConfig.loss"):
        ba.PointRefineConfig(loss="l1")


def test_step_two_edge_cases():
    s = make_problem(frames=6, points=50, seed=3)
    p = s.problem
    args = (p.left, p.right, s.T_true, p.T_right_left)
    # no observations at all: nothing to triangulate, nothing refined
    empty = p.obs.subset(np.zeros(len(p.obs), dtype=bool))
    X, valid = ba.triangulate(*args, empty, 5)
    assert X.shape == (5, 3) and not valid.any() and np.isnan(X).all()
    Xr, cov, rms, inl = ba.refine_points(*args, empty, np.zeros((5, 3)))
    assert np.isnan(cov).all() and inl.size == 0 and rms == 0.0
    # points without observations (after the last observed one too) stay as given, with no covariance
    X0, _ = ba.triangulate(*args, p.obs, len(s.X_true) + 3)
    assert np.isnan(X0[-3:]).all()
    start = np.r_[s.X_true, np.ones((3, 3))]
    Xr, cov, _, inl = ba.refine_points(*args, p.obs, start, ba.PointRefineConfig(workers=2))
    assert np.array_equal(Xr[-3:], np.ones((3, 3))) and np.isnan(cov[-3:]).all()
    assert np.isfinite(cov[:-3]).mean() > 0.9


# ------------------------------------------------------------------------------------- step one


def test_bundle_adjust_poses_improves_on_the_joint_readings(sweep, sweep_ba):
    p, r = sweep.problem, sweep_ba
    rot0, tr0 = pose_error(p.T_vehicle_left_init, sweep.T_true)
    rot1, tr1 = pose_error(r.T_vehicle_left, sweep.T_true)
    assert np.median(rot1) < np.median(rot0) and np.median(tr1) < np.median(tr0)
    # relative poses: from ~2.8 deg (two independent 2-deg readings) to what 0.3 px over ~1500 points allow
    rr0, rt0 = pose_error(_relative(p.T_vehicle_left_init), _relative(sweep.T_true))
    rr1, rt1 = pose_error(_relative(r.T_vehicle_left), _relative(sweep.T_true))
    assert np.median(rr1) < 0.03 and np.median(rr1) < np.median(rr0) / 50
    assert np.median(rt1) < 0.002
    # the absolute yaw is the gauge: the images cannot see it, so the MAP is the mean of the swing readings'
    # errors (all priors equal), known to 2 deg / sqrt(20) = 0.45 deg
    yaw = np.degrees(ba.pose_delta(r.T_vehicle_left, sweep.T_true)[:, 2])
    swing_err = sweep.readings_deg[:, 0] - np.linspace(-20, 20, 20)
    assert np.abs(yaw - swing_err.mean()).max() < 0.03
    # RMS per coordinate ~ sigma = 0.3 px (a few thousand points hardly reduce the DoF)
    assert r.rms_px["poses"] == pytest.approx(0.3, rel=0.05)
    assert r.rms_px["initial"] > 2 * r.rms_px["poses"]
    # outliers found
    assert (~r.inlier[sweep.outlier]).mean() > 0.97
    assert (~r.inlier[~sweep.outlier]).mean() < 0.005


def test_noise_free_converges_to_the_truth():
    s = make_problem(frames=12, points=600, noise_px=0.0, outlier_fraction=0.0, seed=3)
    # loose priors: the images alone fix everything but the gauge (a rigid motion)
    p = replace(s.problem, pose_prior_cov=s.problem.pose_prior_cov * 1e8)
    cfg = ba.BAConfig(max_iterations=40, function_tolerance=1e-15, step_tolerance=1e-12)
    r = ba.bundle_adjust_poses(p, cfg)
    assert r.rms_px["poses"] < 1e-6
    D = r.T_vehicle_left[0] @ invert(s.T_true[0])
    d = ba.pose_delta(invert(D) @ r.T_vehicle_left, s.T_true)
    assert np.abs(d).max() < 1e-6  # rad and m
    Xa = (r.points - D[:3, 3]) @ D[:3, :3]
    ok = np.isfinite(Xa[:, 0])
    assert np.abs(Xa[ok] - s.X_true[ok]).max() < 1e-6


@pytest.mark.slow
def test_two_step_matches_full_ba():
    s = make_problem(frames=20, points=3000, sigma_px=0.3, outlier_fraction=0.03, seed=1, max_views=6)
    p = s.problem
    cfg = ba.BAConfig(pose_points=1000)
    r2 = ba.two_step(p, cfg)
    rf = ba.full_ba(p, cfg)
    e2 = np.abs(r2.points[:, 2] - s.X_true[:, 2])
    ef = np.abs(rf.points[:, 2] - s.X_true[:, 2])
    # the paper: "the difference in the overall accuracy ... is negligible"; target 0.05 cm
    assert abs(np.nanmedian(e2) - np.nanmedian(ef)) < 0.0005
    for r in (r2, rf):
        # RMS per coordinate of the final residuals: a point of n inlier views fits 3 parameters to 2n
        # coordinates of 0.3 px noise, so sigma * sqrt(sum(2n - 3) / sum(2n)); over ~30 k coordinates its
        # sampling error is ~0.5 % (the poses' 6 parameters per frame take another ~0.5 % in the full BA)
        n = np.bincount(p.obs.point[r.inlier], minlength=len(s.X_true))
        n = n[n >= 2]
        assert r.rms_px["points"] == pytest.approx(0.3 * np.sqrt((2 * n - 3).sum() / (2 * n).sum()), rel=0.03)
        # the 8-40 px outliers (27-130 sigma) are all beyond the 5-sigma gate; inliers beyond it: 4e-6
        assert (~r.inlier[s.outlier]).mean() > 0.97
        assert (~r.inlier[~s.outlier]).mean() < 0.005


def test_sample_pose_points_spreads_over_frames(sweep):
    p = sweep.problem
    pts = ba.sample_pose_points(p.obs, 400, len(p.T_vehicle_left_init), 3, 0)
    assert 200 <= len(pts) <= 400 and np.all(np.diff(pts) > 0)
    m = np.isin(p.obs.point, pts)
    per_frame = np.bincount(p.obs.frame[m], minlength=len(p.T_vehicle_left_init))
    assert per_frame.min() > 0.2 * per_frame.mean()


@pytest.mark.slow
def test_gtsam_backend_agrees():
    s = make_problem(frames=8, points=400, sigma_px=0.3, outlier_fraction=0.03, seed=5)
    rn = ba.bundle_adjust_poses(s.problem, ba.BAConfig(backend="numpy"))
    rg = ba.bundle_adjust_poses(s.problem, ba.BAConfig(backend="gtsam"))
    a, t = pose_error(_relative(rg.T_vehicle_left), _relative(rn.T_vehicle_left))
    assert a.max() < 0.01 and t.max() < 0.001
    assert rg.rms_px["poses"] == pytest.approx(rn.rms_px["poses"], rel=0.02)


@pytest.mark.slow
def test_pycolmap_backend_runs_with_position_priors():
    s = make_problem(frames=8, points=400, sigma_px=0.3, outlier_fraction=0.03, seed=5)
    r = ba.bundle_adjust_poses(s.problem, ba.BAConfig(backend="pycolmap"))
    a0, _ = pose_error(_relative(s.problem.T_vehicle_left_init), _relative(s.T_true))
    a1, t1 = pose_error(_relative(r.T_vehicle_left), _relative(s.T_true))
    # position-only priors leave the whole sweep's rotation loose (docs/ba.md), but the relative poses are
    # fixed by the images: far better than the readings, at the precision the noise allows
    assert np.median(a1) < 0.05 and np.median(a1) < np.median(a0) / 20
    assert r.rms_px["poses"] == pytest.approx(0.3, rel=0.1)
    assert (~r.inlier[s.outlier]).mean() > 0.97


# ------------------------------------------------------------------------------------- bad input


def test_bad_config_and_problem():
    with pytest.raises(ParameterError, match="backend"):
        ba.BAConfig(backend="ceres")
    with pytest.raises(ParameterError, match="loss"):
        ba.BAConfig(loss="tukey")
    rig = true_rig(np.random.default_rng(0))
    cam = rig.cameras["left"]
    o = Observations(
        np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int8), np.zeros((0, 2)), np.zeros(0)
    )
    prob = BAProblem(cam, cam, np.eye(4), np.eye(4)[None], np.eye(6)[None] * 1e-4, np.zeros((0, 3)), o)
    with pytest.raises(InspectError, match="no observations"):
        ba.bundle_adjust_poses(prob)
    with pytest.raises(ParameterError, match="pose_prior_cov"):
        ba.bundle_adjust_poses(replace(prob, pose_prior_cov=np.eye(6)))


def test_settle_gauge_finds_the_priors_placement_from_any_start():
    """A rigid motion of the whole reconstruction leaves reprojections unchanged; settle_gauge must put it
    where the priors want it, from anywhere: the same answer from the truth and from the truth moved by
    1 deg of yaw and 5 cm, never a higher prior cost, and points moved with the poses."""
    from inspect_cli.geometry import make_T, rot_axis_angle
    from inspect_cli.survey.ba import prior_terms, settle_gauge

    s = make_problem(frames=30, points=50, seed=3)
    p = s.problem
    info = np.linalg.inv(p.pose_prior_cov)
    G = make_T(rot_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(1.0)), np.array([0.05, -0.03, 0.01]))
    T_a, X_a = settle_gauge(s.T_true, s.X_true, p.T_vehicle_left_init, p.pose_prior_cov)
    T_b, X_b = settle_gauge(
        G @ s.T_true, s.X_true @ G[:3, :3].T + G[:3, 3], p.T_vehicle_left_init, p.pose_prior_cov
    )
    assert np.allclose(T_a, T_b, atol=1e-9)
    assert np.allclose(X_a, X_b, atol=1e-8)
    cost = lambda T: prior_terms(T, p.T_vehicle_left_init, info)[2]  # noqa: E731
    assert cost(T_a) <= cost(s.T_true) + 1e-9
    assert cost(T_b) < cost(G @ s.T_true)
    # relative poses and the points' place in the cameras are untouched
    from inspect_cli.geometry import invert, transform_points

    assert np.allclose(invert(T_a[0]) @ T_a[5], invert(s.T_true[0]) @ s.T_true[5], atol=1e-9)
    assert np.allclose(
        transform_points(invert(T_a[2]), X_a), transform_points(invert(s.T_true[2]), s.X_true), atol=1e-9
    )


# ------------------------------------------------------------------------------------------- CLI

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "tiny-site"


@pytest.fixture(scope="module")
def sample_prior(tmp_path_factory) -> Path:
    """The LiDAR prior of samples/tiny-site with its true rig (as ``inspect prior`` writes it)."""
    from inspect_cli.prior import PriorConfig
    from inspect_cli.prior import run as prior_run
    from inspect_cli.rig import load_rig

    p = tmp_path_factory.mktemp("prior") / "prior.tif"
    prior_run(SAMPLE, load_rig(SAMPLE / "truth" / "rig.yaml"), PriorConfig(), p)
    return p


def _survey_args(prior: Path, out: Path) -> list[str]:
    return [
        "-q",
        "survey",
        str(SAMPLE),
        "--rig",
        str(SAMPLE / "truth" / "rig.yaml"),
        "--prior",
        str(prior),
    ] + [
        "-o",
        str(out),
    ]


@pytest.mark.slow
def test_cli_survey_with_the_gtsam_backend(sample_prior, tmp_path):
    from inspect_cli.cli.main import app
    from inspect_cli.survey.evaluate import evaluate

    out = tmp_path / "o"
    r = CliRunner().invoke(app, [*_survey_args(sample_prior, out), "--ba-backend", "gtsam", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["ba_backend"] == "gtsam"
    # the bound tests/test_survey.py puts on the default (numpy) survey of the tiny preset, where one pixel
    # is ~2 cm on the ground: the backends differ in step one only, by far less than that (docs/ba.md)
    assert evaluate(out, SAMPLE / "truth" / "asbuilt.tif")["aligned"]["median_abs_cm"] < 1.5


def test_cli_survey_refuses_an_unknown_ba_backend(sample_prior, tmp_path):
    from inspect_cli.cli.main import app

    out = tmp_path / "o"
    r = CliRunner().invoke(app, [*_survey_args(sample_prior, out), "--ba-backend", "ceres"])
    assert r.exit_code != 0 and "--ba-backend" in r.output and "ceres" in r.output
    assert "Traceback" not in r.output and not out.exists()
