"""The mount refinement (issue 19): the sweep's poses weighed against the rig's statement of the camera's
place, and the error budget of a survey that used it. No survey: the poses' estimates are drawn."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from inspect_cli.rig import Transform
from inspect_cli.simulate import rigs
from inspect_cli.survey.mount_check import (
    boom_to_offset,
    mount_offset,
    observable_by_poses,
    offset_prior,
    refined_rig,
)
from inspect_cli.survey.mount_check.refine import OBSERVED, REFINED_SOURCE
from inspect_cli.survey.placement_budget import placement_budget

BOOM_DEG = 20.0
R_SIGMA = (math.radians(0.08), 0.004, 0.0035)
"""The poses' 1-sigma of roll (rad), x, y (m): what the standard sweep's fit states (docs/mount_check.md)."""


def _calibrated_like() -> object:
    """The CAD rig with the covariances `calibrate all` writes: T_boom_left to 0.04 deg and 3 mm (l2c, s2v),
    the cabin frame's level to 0.05 deg, its yaw 1 deg, its x, y 3 cm (CAD) and its height 5 mm."""
    rig = rigs.nominal_rig()
    tb, tc = rig.transforms["T_boom_left"], rig.transforms["T_cabin_lidar_cabin"]
    cb = np.diag([math.radians(0.04) ** 2] * 3 + [0.003**2] * 3)
    cc = np.diag([math.radians(0.05) ** 2] * 2 + [math.radians(1.0) ** 2] + [0.03**2] * 2 + [0.005**2])
    rig = rig.with_transform(Transform(tb.name, tb.matrix, cb, source="s2v"))
    return rig.with_transform(Transform(tc.name, tc.matrix, cc, source="s2v"))


def _check(z: np.ndarray, R: np.ndarray) -> dict:
    """A ``MountCheck.to_dict`` with the poses' estimates ``z`` (roll rad, x, y m) and their covariance."""
    values = (math.degrees(z[0]), z[1], z[2])
    return {
        "estimates": [
            {"name": n, "value": float(v), "reference": "poses"}
            for n, v in zip(("roll_deg", "x_m", "y_m"), values, strict=True)
        ],
        "poses_covariance": R.tolist(),
    }


def test_refinement_weighs_the_poses_against_the_rig():
    """Offsets drawn from what the rig states, measured with the poses' noise: the refined mount's remaining
    error has the posterior's sigma, and beats both the rig as it was (on x, y: CAD 3 cm against 4 mm) and
    the poses alone (on the roll: the calibration's 0.06 deg against the poses' 0.08)."""
    rig = _calibrated_like()
    P = offset_prior(rig, BOOM_DEG)
    R = np.diag(np.square(R_SIGMA))
    rng = np.random.default_rng(3)
    n = 200
    truth = rng.multivariate_normal(np.zeros(6), P, n)
    noise = rng.multivariate_normal(np.zeros(3), R, n)
    left, raw, kept, z_post = [], [], [], []
    _, c, _ = _geometry(rig)
    seen = observable_by_poses(rig, BOOM_DEG)[list(OBSERVED)]  # what the poses estimate of an offset
    for delta, e in zip(truth, noise, strict=True):
        z = seen @ delta + e
        moved, applied = refined_rig(rig, _check(z, R), BOOM_DEG)
        assert applied["conflict"]["prior_used"]
        true_rig = rig.with_transform(_moved_by(rig, delta, c))
        rest = mount_offset(moved, true_rig, BOOM_DEG)  # where the camera is against the refined rig
        left.append(np.r_[math.radians(rest[0]), rest[3:5]])
        raw.append(delta[list(OBSERVED)] - z)  # the poses' estimate applied whole
        kept.append(delta[list(OBSERVED)])
        z_post.append(
            [
                applied["posterior_sigma"]["roll_deg"],
                applied["posterior_sigma"]["x_m"],
                applied["posterior_sigma"]["y_m"],
            ]
        )
    left, raw, kept = (np.array(v) for v in (left, raw, kept))
    post = np.array(z_post)[0] * np.array([math.pi / 180, 1.0, 1.0])
    ms = {k: np.mean(v**2, axis=0) for k, v in (("left", left), ("raw", raw), ("kept", kept))}
    # The remaining error's mean square against the posterior's variance: a chi-square of n draws per
    # component, within 3 of its standard errors (sqrt(2 / n)).
    np.testing.assert_allclose(ms["left"] / post**2, 1.0, atol=3 * math.sqrt(2 / n))
    assert np.all(ms["left"] < ms["kept"]) and np.all(ms["left"] < ms["raw"])
    assert ms["left"][1] < 0.05 * ms["kept"][1]  # x: 3 cm -> millimetres
    # The moved T_boom_left states the posterior (the budget reads it).
    Jb = boom_to_offset(rig, BOOM_DEG)
    C = Jb @ moved.transforms["T_boom_left"].covariance @ Jb.T
    np.testing.assert_allclose(np.sqrt(np.diag(C)[list(OBSERVED)]), post, rtol=1e-6)
    assert moved.transforms["T_boom_left"].source == REFINED_SOURCE


def _geometry(rig):
    from inspect_cli.survey.mount_check.motion import cabin_geometry

    return cabin_geometry(rig, BOOM_DEG)


def _moved_by(rig, delta: np.ndarray, c: np.ndarray) -> Transform:
    """``T_boom_left`` with the camera moved by ``delta`` in the cabin frame (where it really is)."""
    from inspect_cli.geometry import invert
    from inspect_cli.survey.mount_check import mount_motion

    T_cb, _, _ = _geometry(rig)
    tb = rig.transforms["T_boom_left"]
    return Transform(
        tb.name, invert(T_cb) @ mount_motion(delta, c) @ T_cb @ tb.matrix, tb.covariance, source="truth"
    )


def test_a_knocked_mount_drops_the_rigs_statement(caplog):
    """A camera 20 cm off the rig that states 3 cm: the statement is contradicted, not used; the poses decide."""
    rig = _calibrated_like()
    R = np.diag(np.square(R_SIGMA))
    z = np.array([math.radians(0.5), 0.20, -0.05])
    with caplog.at_level(logging.WARNING, logger="inspect_cli"):
        _, applied = refined_rig(rig, _check(z, R), BOOM_DEG)
    assert (
        not applied["conflict"]["prior_used"] and applied["conflict"]["chi2"] > applied["conflict"]["bound"]
    )
    assert any("contradict" in r.getMessage() for r in caplog.records)
    assert applied["x_m"] == pytest.approx(0.20, abs=1e-3) and applied["y_m"] == pytest.approx(
        -0.05, abs=1e-3
    )
    assert applied["roll_deg"] == pytest.approx(0.5, abs=0.01)
    # A degenerate estimate (NaN from a failed fit) or a covariance that is none: nothing moves, no NaN rig.
    same, kept = refined_rig(rig, _check(np.array([np.nan, 0.01, 0.0]), R), BOOM_DEG)
    assert same is rig and "kept" in kept
    same, kept = refined_rig(rig, _check(z, -100 * R), BOOM_DEG)
    assert same is rig and "degenerate" in kept["kept"]
    # survey.json writes a failed fit's NaN as null: read back, it keeps the rig too.
    check = _check(z, R)
    check["estimates"][1]["value"] = None
    check["poses_covariance"][0][0] = None
    same, kept = refined_rig(rig, check, BOOM_DEG)
    assert same is rig and "degenerate" in kept["kept"]
    # Without poses' estimates (a single pair) nothing moves.
    same, nothing = refined_rig(rig, {"estimates": [], "poses_covariance": None}, BOOM_DEG)
    assert same is rig and nothing == {}


def test_budget_of_a_refined_rig_counts_the_cabin_inside_the_mount():
    """The refined rig's budget: the cabin frame's level and x, y are inside the camera mount's posterior (no
    link of their own), and the whole budget shrinks by what the sweep saw."""
    from test_placement_budget import _plane_dem, _readings

    rig = _calibrated_like()
    R = np.diag(np.square(R_SIGMA))
    moved, _ = refined_rig(rig, _check(np.zeros(3), R), BOOM_DEG)
    r, t = _readings()
    dem = _plane_dem()
    before = {x.name: x for x in placement_budget(rig, r, t, dem).links}
    after = {x.name: x for x in placement_budget(moved, r, t, dem).links}
    assert before["cabin LiDAR x, y"].rms_cm > 1.0  # 3 cm CAD per axis on a 25 deg slope
    for name in ("cabin LiDAR x, y", "cabin frame level"):
        assert after[name].rms_cm == 0.0 and after[name].source == "fitted (sweep)"
    assert after["camera mount"].source == "fitted (sweep)"
    # The update only takes information in: the mount's link is below the three it replaces together ...
    three = ("cabin LiDAR x, y", "cabin frame level", "camera mount")
    together = math.sqrt(sum(before[k].rms_cm ** 2 for k in three))
    assert after["camera mount"].rms_cm < 0.5 * together
    # ... and with poses that say nothing (their sigma 10^4 times larger) it is those three exactly: the prior
    # holds the cabin's level and x, y and the mount as the budget counts them, mapped without loss.
    vague, _ = refined_rig(rig, _check(np.zeros(3), R * 1e8), BOOM_DEG)
    same = {x.name: x for x in placement_budget(vague, r, t, dem).links}
    assert same["camera mount"].rms_cm == pytest.approx(together, rel=1e-4)
    # The cabin's height and yaw, which a swing cannot see, stay as they were.
    for name in ("cabin frame height", "cabin frame yaw"):
        assert after[name].rms_cm == pytest.approx(before[name].rms_cm)


def test_a_refinement_nobody_asked_for_keeps_a_contradicted_rig(caplog):
    """``refine_mount=None`` (auto) never moves a mount the poses say is knocked: the rig stays, with a warning."""
    rig = _calibrated_like()
    z = np.array([math.radians(0.5), 0.20, -0.05])
    with caplog.at_level(logging.WARNING, logger="inspect_cli"):
        same, applied = refined_rig(rig, _check(z, np.diag(np.square(R_SIGMA))), BOOM_DEG, trust_poses=False)
    assert same is rig and "kept" in applied and applied["conflict"]["chi2"] > applied["conflict"]["bound"]
    assert any("kept as it was" in r.getMessage() for r in caplog.records)


def test_auto_refine_is_for_site_coordinates_and_a_cad_camera_place():
    """Auto: a site-coordinate multi-view survey whose rig keeps the camera's x, y at CAD; not a vehicle-frame
    one, not the single-view one, not the simulator's exact rig, not a rig that states x, y to millimetres."""
    from types import SimpleNamespace

    from inspect_cli.survey.config import SurveyConfig
    from inspect_cli.survey.run import auto_refine

    sweep = SimpleNamespace(
        readings_deg=np.c_[np.linspace(-30, 30, 12), np.full((12, 3), [BOOM_DEG, 10, -100])]
    )

    def inputs(rig, frame=object(), method="multi-view"):
        return SimpleNamespace(rig=rig, sweep=sweep, site_frame=frame, config=SurveyConfig(method=method))

    cad = _calibrated_like()
    assert auto_refine(inputs(cad))
    assert not auto_refine(inputs(cad, frame=None))
    assert not auto_refine(inputs(cad, method="single-view"))
    assert not auto_refine(inputs(rigs.true_rig(np.random.default_rng(0))))
    tc = cad.transforms["T_cabin_lidar_cabin"]
    tight = np.diag([math.radians(0.05) ** 2] * 2 + [math.radians(1.0) ** 2] + [0.002**2] * 2 + [0.005**2])
    assert not auto_refine(inputs(cad.with_transform(Transform(tc.name, tc.matrix, tight, source="s2v"))))
    # A rig the sweep refined (saved and given again) states the cabin inside its mount: not twice, not again.
    refined, _ = refined_rig(cad, _check(np.zeros(3), np.diag(np.square(R_SIGMA))), BOOM_DEG)
    assert not auto_refine(inputs(refined))
