"""The survey's mount check (issue 18): a knocked camera mount, a rig of another machine, one camera moved
against the other, each warned about with its figures; the right rig not.

One survey per case on the tiny site (smooth-slope, seed 0, 12 frames at 320x180): multi-view for the
boom mount (its poses are the check's first reference), single-view for the stereo pair (its one pair
is enough for the epipolar residual and costs a fraction). The right rig's multi-view survey is
test_survey.py's ``tiny_survey`` (test_survey_mount_check_quiet_with_the_right_rig).
"""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest

from inspect_cli.geometry import make_T, rot_x
from inspect_cli.rig import Transform, load_rig, save_rig
from inspect_cli.survey import run as sr
from inspect_cli.survey.config import SurveyConfig
from inspect_cli.survey.mount_check import (
    MountCheckConfig,
    mount_motion,
    mount_offset,
    observable_by_poses,
    rig_mount_covariance,
)


@pytest.fixture(scope="module")
def prior(tiny_prior):
    """The tiny site's LiDAR prior, made with its true rig (conftest's session ``tiny_prior``; read only)."""
    return tiny_prior


def _moved(rig, name: str, M_child: np.ndarray, shift_parent_m=(0.0, 0.0, 0.0)):
    """``rig`` with transform ``name`` turned by ``M_child`` in its child frame, then shifted in its parent's."""
    tr = rig.transforms[name]
    T = tr.matrix @ M_child
    T[:3, 3] += shift_parent_m
    return rig.with_transform(Transform(name, T, tr.covariance, tr.rms, tr.rms_unit, tr.source))


def _survey(site, rig, prior, out, method, caplog):
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="inspect_cli"):
        sr.run(site, rig, prior, out, SurveyConfig(method=method))
    mount = json.loads((out / "survey.json").read_text())["mount_check"]
    warned = [r.getMessage() for r in caplog.records if "mount check" in r.getMessage()]
    return mount, warned


def _by_name(mount: dict) -> dict:
    return {e["name"]: e for e in mount["estimates"]}


def test_mount_motion_moves_the_centre_and_turns_about_it():
    c = np.array([3.0, 0.5, 2.0])
    d = np.r_[0.01, -0.02, 0.03, 0.04, -0.05, 0.06]
    M = mount_motion(d, c)
    np.testing.assert_allclose(M[:3, :3] @ c + M[:3, 3], c + d[3:], atol=1e-12)


def test_what_the_poses_cannot_see_is_projected_out(tiny_site_no_calibration):
    rig = load_rig(tiny_site_no_calibration / "truth" / "rig.yaml")
    P = observable_by_poses(rig, 19.0)
    np.testing.assert_allclose(P @ P, P, atol=1e-12)  # a projection
    # A turn about the swing axis and a vertical shift are the swing offset and nothing for the poses.
    np.testing.assert_allclose(P @ np.r_[0, 0, 0, 0, 0, 1.0], 0, atol=1e-12)
    # Pitch, yaw and z of what the poses see are zero.
    d = P @ np.r_[0.01, 0.02, 0.03, 0.04, 0.05, 0.06]
    np.testing.assert_allclose(d[[1, 2, 5]], 0, atol=1e-12)
    assert not rig_mount_covariance(rig, 19.0).any()  # a truth rig states no covariance


def test_the_right_rig_gives_no_warning_single_view(tiny_site_no_calibration, prior, tmp_path, caplog):
    site = tiny_site_no_calibration
    mount, warned = _survey(site, site / "truth" / "rig.yaml", prior, tmp_path / "s", "single-view", caplog)
    assert warned == [] and mount["ok"]
    # One pair has no relative motion to compare with the chain's.
    assert {e["reference"] for e in mount["estimates"]} == {"prior", "stereo"}


def test_a_knocked_boom_mount_is_warned_about(tiny_site_no_calibration, prior, tmp_path, caplog):
    """T_boom_left turned 1.5 deg about the left camera's x axis and shifted 3 cm along the boom."""
    site = tiny_site_no_calibration
    truth = load_rig(site / "truth" / "rig.yaml")
    knocked = _moved(truth, "T_boom_left", make_T(rot_x(math.radians(1.5)), np.zeros(3)), (0.03, 0.0, 0.0))
    path = save_rig(knocked, tmp_path / "knocked.yaml")
    mount, warned = _survey(site, path, prior, tmp_path / "s", "multi-view", caplog)
    assert not mount["ok"]
    assert any("recalibrate c2c/l2c" in w and str(path) in w for w in warned), warned
    assert any("visual poses" in w for w in warned) and any("LiDAR prior" in w for w in warned)
    est = _by_name(mount)
    # Where the camera is against the rig the survey ran with, as the poses can see it (their roll and
    # horizontal shift, pitch/yaw/z projected out). Its sigma is the stated sensor errors' (swing
    # encoder, boom IMU, the pose floor of ba.pose_prior_covariance, propagated through the fit):
    # the estimate lies within 4 of them.
    boom = float(np.median(np.loadtxt(site / "survey" / "frames.csv", delimiter=",", skiprows=1, usecols=3)))
    d = mount_offset(knocked, truth, boom)
    seen = observable_by_poses(knocked, boom) @ np.r_[np.radians(d[:3]), d[3:]]
    for name, value in (("roll_deg", math.degrees(seen[0])), ("x_m", seen[3]), ("y_m", seen[4])):
        assert abs(est[name]["value"] - value) < 4 * est[name]["sigma"], (name, est[name], value)
    assert est["x_m"]["exceeds"] and abs(est["x_m"]["value"]) > MountCheckConfig().floor_m
    # The pitch lifts the camera's view: the survey stands off the prior by centimetres.
    assert est["dem_offset_m"]["exceeds"]


def test_a_moved_right_camera_is_warned_about(tiny_site_no_calibration, prior, tmp_path, caplog):
    """T_right_left turned 0.5 deg about the left camera's x axis: the pair's epipolar residual shows it."""
    site = tiny_site_no_calibration
    truth = load_rig(site / "truth" / "rig.yaml")
    moved = _moved(truth, "T_right_left", make_T(rot_x(math.radians(0.5)), np.zeros(3)))
    path = save_rig(moved, tmp_path / "moved.yaml")
    mount, warned = _survey(site, path, prior, tmp_path / "s", "single-view", caplog)
    assert any("epipolar" in w and "recalibrate c2c" in w for w in warned), warned
    est = _by_name(mount)["stereo_x_deg"]
    # The right camera turned 0.5 deg about x shifts every right point vertically by f * 0.5 deg; the
    # tracks' own noise is a few hundredths of a pixel (its sigma), so it is found to a few of them,
    # and the turn about the optical axis (none) stays below the floor.
    assert abs(abs(est["value"]) - 0.5) < max(4 * est["sigma"], 0.02)
    assert not _by_name(mount)["stereo_z_deg"]["exceeds"]


def test_a_rig_of_another_machine_is_warned_about(tiny_site_no_calibration, prior, tmp_path, caplog):
    """The tiny preset's true rig of another simulated machine (seed 1) on this site's survey."""
    from inspect_cli.simulate import rigs
    from inspect_cli.simulate.config import sensor_rig
    from inspect_cli.simulate.run import config_for

    other = sensor_rig(rigs.true_rig(np.random.default_rng(1)), config_for("smooth-slope", "tiny", 1))
    path = save_rig(other, tmp_path / "other.yaml")
    mount, warned = _survey(tiny_site_no_calibration, path, prior, tmp_path / "s", "single-view", caplog)
    assert not mount["ok"] and warned
    assert all("recalibrate" in w for w in warned)


@pytest.mark.slow
def test_refine_mount_applies_what_the_poses_see(tiny_site_no_calibration, prior, tmp_path):
    """``refine_mount`` on the knocked mount: the second survey's poses agree with the chain, and
    survey.json says what was applied and how much the DEM moved (two surveys: slow)."""
    site = tiny_site_no_calibration
    truth = load_rig(site / "truth" / "rig.yaml")
    knocked = _moved(truth, "T_boom_left", make_T(rot_x(math.radians(1.5)), np.zeros(3)), (0.03, 0.0, 0.0))
    path = save_rig(knocked, tmp_path / "knocked.yaml")
    res = sr.run(site, path, prior, tmp_path / "s", SurveyConfig(), refine_mount=True)
    ref = res.summary["mount_refine"]
    before = {e["name"]: e for e in ref["mount_check_before"]["estimates"]}
    applied = ref["applied"]
    # What was applied is what the poses saw, weighed against the rig's statement (a truth rig states no
    # covariance: the CAD mount's): each observed component by its gain, the rest by the prior's correlations.
    for k in ("roll_deg", "x_m", "y_m"):
        assert 0 < applied["gain"][k] <= 1 and np.sign(applied[k]) == np.sign(before[k]["value"])
        assert abs(applied[k]) <= abs(before[k]["value"]) * 1.05
    after = _by_name(res.summary["mount_check"])
    for name in ("roll_deg", "x_m", "y_m"):
        # What the poses saw is gone, to within the sigma they see it by.
        assert abs(after[name]["value"]) < 4 * after[name]["sigma"], after[name]
    # The 5 cm shift of the camera's centre moves the survey by centimetres, not millimetres.
    assert ref["dem_change_m"]["cells"] > 1000 and abs(ref["dem_change_m"]["median"]) > 0.01


def test_refine_mount_needs_the_sweep(tiny_site_no_calibration, prior, tmp_path):
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app
    from inspect_cli.errors import ParameterError

    site = tiny_site_no_calibration
    with pytest.raises(ParameterError, match="multi-view"):
        sr.run(
            site,
            site / "truth" / "rig.yaml",
            prior,
            tmp_path / "s",
            SurveyConfig(method="single-view"),
            refine_mount=True,
        )
    args = ["survey", str(site), "--prior", str(prior), "-o", str(tmp_path / "c"), "--method", "single-view"]
    r = CliRunner().invoke(app, [*args, "--refine-mount"])
    assert r.exit_code == 1 and "--refine-mount" in r.output and not (tmp_path / "c").exists()
