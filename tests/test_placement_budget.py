"""The placement chain's error budget (issue 19): the propagation, each link against what it must give on a
plane, and the GNSS part against the spread of many simulated GNSS tracks through placement.py's fit."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest

from inspect_cli.geometry import from_rotvec, rotvec
from inspect_cli.georef import T_site_vehicle_from, load_crs
from inspect_cli.io.dem import Dem, Grid
from inspect_cli.placement import Placement, fit_placement
from inspect_cli.placement_model import elevation_change
from inspect_cli.simulate import rigs
from inspect_cli.simulate.config import config_for, georef_for, sweep_swing_deg
from inspect_cli.simulate.gnss import antenna_truth, fix_times_s, simulate_fixes
from inspect_cli.site_frame import similarity
from inspect_cli.survey.placement_budget import BudgetAssumptions, placement_budget

ORIGIN = (674_000.0, 6_580_000.0, 30.0, 37.0)
SLOPE = math.tan(math.radians(25.0))


def _surface(x, y):
    return 0.3 * x - 0.05 * x**2 + 0.02 * x * y + 0.1 * y


def test_elevation_change_is_the_first_order_of_a_moved_surface():
    # A curved surface turned by 2 mrad about a point and shifted 1 cm: the elevation over fixed cells
    # found by moving the surface exactly, against the linear formula; they differ at second order
    # (omega^2 r and omega t: 1e-5 m at these sizes).
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-5, 5, (2, 200))
    p = np.c_[x, y, _surface(x, y)]
    g = np.c_[0.3 - 0.1 * x + 0.02 * y, 0.02 * x + 0.1]
    w, c, t = np.array([1e-3, -1.5e-3, 0.8e-3]), np.array([1.0, -2.0, 0.5]), np.array([0.01, -0.006, 0.004])
    R = from_rotvec(w[None])[0]
    # The moved surface's height above each (x, y): z solves p = c + R^T (q - t - c) on the old surface.
    z = p[:, 2].copy()
    for _ in range(20):
        q = np.c_[x, y, z]
        back = c + (q - t - c) @ R
        z = z + _surface(back[:, 0], back[:, 1]) - back[:, 2]
    dz = elevation_change(p, g, w, c, t)[0]
    np.testing.assert_allclose(dz, z - p[:, 2], atol=5e-5)


def _plane_dem(T_site_vehicle=None, crs=None) -> Dem:
    """A 25 deg slope over the vehicle-frame ROI x 3..9 m, y -3..3 m (falling away from the machine)."""
    if T_site_vehicle is None:
        g = Grid.covering(3, 9, -3, 3, 0.1)
        X, Y = g.centers()
        return Dem(g, {"elevation": -SLOPE * X})
    E0, N0, H0 = T_site_vehicle[:3, 3]
    g = Grid.covering(E0 - 10, E0 + 10, N0 - 10, N0 + 10, 0.1)
    X, Y = g.centers()
    v = np.stack([X - E0, Y - N0, np.zeros_like(X)], -1) @ T_site_vehicle[:3, :3]
    inside = (v[..., 0] > 3) & (v[..., 0] < 9) & (np.abs(v[..., 1]) < 3)
    return Dem(g, {"elevation": np.where(inside, H0 - SLOPE * v[..., 0], np.nan)}, crs.text)


def _readings(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    cfg = config_for("smooth-slope", "tiny", 0)
    t = np.linspace(0, cfg.sweep_duration_s, n)
    sw = sweep_swing_deg(cfg, t)
    return np.c_[sw, np.full((n, 3), [20.0, 10.0, -100.0])], t


def test_vehicle_frame_budget_on_a_plane():
    rig = rigs.nominal_rig()  # CAD: every gauge link at its assumed sigma
    r, t = _readings()
    dem = _plane_dem()
    b = placement_budget(rig, r, t, dem)
    assert b.coordinates == "vehicle" and not b.placement_applicable
    names = [ln.name for ln in b.links]
    assert not any(n.startswith("GNSS") or n.startswith("antenna") for n in names)
    ln = {x.name: x for x in b.links}
    # A swing offset turns the survey about the swing axis: on z = -a x a turn w moves z by a w y.
    X, Y = dem.grid.centers()
    w = math.radians(BudgetAssumptions().swing_offset_deg)
    assert ln["swing encoder offset"].rms_cm == pytest.approx(
        100 * SLOPE * w * np.sqrt(np.mean(Y**2)), rel=1e-3
    )
    assert ln["swing encoder offset"].bias_cm == pytest.approx(100 * SLOPE * w * abs(np.mean(Y)), abs=1e-6)
    # The cabin frame's height is a 1:1 elevation bias.
    assert ln["cabin frame height"].bias_cm == pytest.approx(
        100 * BudgetAssumptions().cabin_height_m, rel=1e-3
    )
    assert b.total_cm == pytest.approx(math.sqrt(sum(x.rms_cm**2 for x in b.links)), rel=1e-9)
    assert b.largest.rms_cm == max(x.rms_cm for x in b.links)
    for x in b.links:
        assert x.rms_cm**2 == pytest.approx(x.bias_cm**2 + x.varying_cm**2, rel=1e-6, abs=1e-12)
    s = json.loads(json.dumps(b.summary()))
    assert s["placement"] == "not applicable (vehicle frame)" and len(s["links"]) == len(b.links)
    # The true rig of the simulator: its gauge is exact, only the joint readings' noise remains.
    tb = placement_budget(rigs.true_rig(np.random.default_rng(0)), r, t, dem)
    assert {x.name for x in tb.links if x.rms_cm > 0} == {
        "swing encoder noise",
        "boom IMU noise",
        "pose floor (vibration, mount play)",
    }


def test_what_a_plane_cannot_take_up():
    """``nonplanar_cm``: on a plane every rigid motion changes the elevation by a plane, so control points'
    offset and tilts take up every link; over relief a horizontal shift leaves what the slope's change does."""
    rig = rigs.nominal_rig()
    r, t = _readings()
    flat = placement_budget(rig, r, t, _plane_dem())
    assert flat.nonplanar_cm < 1e-6 * flat.total_cm
    g = Grid.covering(3, 9, -3, 3, 0.1)
    X, Y = g.centers()
    curved = placement_budget(rig, r, t, Dem(g, {"elevation": _surface(X, Y)}))
    ln = {x.name: x for x in curved.links}
    # The cabin LiDAR's x, y shifts the camera horizontally: dz = -g . t with g changing over the ROI.
    xy = ln["cabin LiDAR x, y"]
    assert 0.05 * xy.varying_cm < xy.nonplanar_cm <= xy.varying_cm + 1e-9
    # A lift stays an offset.
    assert ln["cabin frame height"].nonplanar_cm < 1e-9
    assert curved.nonplanar_cm == pytest.approx(math.sqrt(sum(x.nonplanar_cm**2 for x in curved.links)))
    # Once control points corrected the placement, the stated sigma keeps it beside the fit's.
    from inspect_cli.survey.control_points import after_control

    doc = {"placement_sigma_cm": curved.total_cm, "placement_budget": curved.summary()}
    ctrl = {"applied": True, "points_used": 5, "correction_sigma_cm": {"rms": 0.3}}
    out = after_control(doc, {**ctrl, "held": ["t_x", "t_y", "omega_z"]})
    assert out["placement_sigma_cm"] == pytest.approx(math.hypot(0.3, curved.nonplanar_cm), abs=1e-4)
    assert out["placement_budget"]["control"]["nonplanar_cm"] == pytest.approx(curved.nonplanar_cm, abs=1e-4)
    # With the horizontal shift and the turn fitted too (relief that shows them), every rigid link is taken up.
    assert after_control(doc, {**ctrl, "held": []})["placement_sigma_cm"] == pytest.approx(0.3)


@pytest.fixture(scope="module")
def gnss_case():
    """A level machine in EPSG:3006, its cabin's fixes (RTK noise and bias of the simulator) over a tiny sweep."""
    cfg = config_for("smooth-slope", "tiny", 0)
    geo = georef_for("EPSG:3006", ORIGIN)
    crs = load_crs(geo.crs, "EPSG:3006")
    T = T_site_vehicle_from(*geo.site_origin)
    Tcg = rigs.nominal_T_cabin_gnss()
    truth = antenna_truth(cfg, fix_times_s(cfg, geo), similarity(T, 1.0), Tcg)
    r, t = _readings(cfg.frames)
    rig = rigs.with_gnss(rigs.nominal_rig(), Tcg, "nominal")
    return {
        "cfg": cfg,
        "geo": geo,
        "crs": crs,
        "T": T,
        "Tcg": Tcg,
        "truth": truth,
        "r": r,
        "t": t,
        "rig": rig,
    }


def _fit(case, rng):
    fx = simulate_fixes(case["truth"], case["geo"], 1.0, rng, Path("gnss.csv"))
    logging.disable(logging.WARNING)  # "level assumed", once per fit
    try:
        return fx, fit_placement(fx, case["t"], case["r"][:, 0], 0.0, case["Tcg"], case["crs"])
    finally:
        logging.disable(logging.NOTSET)


def test_site_budget_links(gnss_case):
    c = gnss_case
    fx, pl = _fit(c, np.random.default_rng(5))
    dem = _plane_dem(c["T"], c["crs"])
    b = placement_budget(c["rig"], c["r"], c["t"], dem, pl, c["crs"], fx)
    ln = {x.name: x for x in b.links}
    assert b.coordinates == "site" and b.placement_applicable and b.placement_source == "gnss"
    v = ln["GNSS placement, vertical"]
    assert v.rms_cm == pytest.approx(100 * v.sigma, rel=1e-6) and v.varying_cm < 1e-6
    # The fit's azimuth takes the swing offset's turn out of the site coordinates (placement.py).
    assert ln["swing encoder offset"].rms_cm < 1e-6
    # The antenna's height is the fitted height's, 1:1: its bias at least the lever arm's sigma.
    s = BudgetAssumptions().antenna_lever_arm_m
    assert ln["antenna lever arm"].bias_cm >= 100 * s * (1 - 1e-6)
    # A clock offset dt turns the fitted azimuth by the swing rate times dt (1 deg/s on average here).
    h = ln["GNSS placement, heading"]
    per_rad = h.rms_cm / math.radians(h.sigma)
    rate = math.radians(np.ptp(c["r"][:, 0]) / np.ptp(c["t"]))
    assert ln["GNSS-camera time sync"].rms_cm == pytest.approx(
        per_rad * rate * BudgetAssumptions().sync_s, rel=0.25
    )
    # site.yaml's placement instead: nothing absorbs the swing offset, and its sigmas are the stated ones.
    sy = Placement(c["T"], 0.02, 0.03, 0.1, "site.yaml", 0, {}, {}, False)
    by = {x.name: x for x in placement_budget(c["rig"], c["r"], c["t"], dem, sy, c["crs"]).links}
    assert by["swing encoder offset"].rms_cm > 0.1
    assert by["site.yaml placement, vertical"].rms_cm == pytest.approx(3.0, rel=1e-6)
    assert "antenna lever arm" not in by and by["tilt"].sigma == BudgetAssumptions().tilt_deg


def test_gnss_part_matches_the_spread_of_many_tracks(gnss_case):
    # N simulated GNSS tracks (white noise and random-walk bias as the simulator draws them), each fitted
    # by placement.fit_placement with exact swing readings, each fit's error carried to the 25 deg
    # plane over the ROI; the pooled RMS against the budget's three GNSS links.
    c = gnss_case
    dem = _plane_dem(c["T"], c["crs"])
    ok = np.isfinite(dem.elevation)
    X, Y = dem.grid.centers()
    p = np.c_[X[ok], Y[ok], dem.elevation[ok]]
    grad = np.broadcast_to(-SLOPE * c["T"][:2, 0], (len(p), 2))
    rng = np.random.default_rng(0)
    n = 150
    ms, pred = [], []
    for i in range(n):  # one fit per draw: the draws are what is measured
        fx, pl = _fit(c, rng)
        Tf, T = pl.T_site_vehicle, c["T"]
        w = rotvec((Tf[:3, :3] @ T[:3, :3].T)[None])[0]
        dz = 100 * elevation_change(p, grad, w, T[:3, 3], Tf[:3, 3] - T[:3, 3])[0]
        ms.append(np.mean(dz**2))
        if i < 3:  # the budget hardly changes between draws (only the residuals' white scatter)
            b = placement_budget(c["rig"], c["r"], c["t"], dem, pl, c["crs"], fx)
            pred.append(sum(x.rms_cm**2 for x in b.links if x.name.startswith("GNSS placement")))
    measured, predicted = math.sqrt(np.mean(ms)), math.sqrt(np.mean(pred))
    # One vertical error per draw dominates: the pooled RMS of n draws is within 3 / sqrt(2 n) (17 %
    # at n = 150, 3 sigma) of its expectation. The simulator's bias walk keeps growing through the
    # sweep (std x sqrt(1 + 31 s / 300 s) at its middle, +5 %) beyond the fixes' stated bias, and its
    # change within the sweep reads as white noise in the residuals (a few %): the budget is expected
    # to sit up to ~10 % below the measured spread.
    print(f"GNSS part: measured {measured:.3f} cm over {n} draws, budget {predicted:.3f} cm")
    tol = 3 / math.sqrt(2 * n)
    assert 1 - tol < measured / predicted < 1.10 + tol, (measured, predicted)
    # placement.py states the same figure (white noise taken out): its vertical sigma is the budget's link,
    # and the 2.5 cm a fix states (white and bias together) would have overstated the spread.
    ln = {x.name: x for x in placement_budget(c["rig"], c["r"], c["t"], dem, pl, c["crs"], fx).links}
    assert ln["GNSS placement, vertical"].sigma == pytest.approx(pl.sigma_vertical_m, rel=1e-12)
    assert ln["GNSS placement, horizontal"].sigma == pytest.approx(pl.sigma_horizontal_m, rel=1e-12)
    stated = pl.sigma_parts["stated"]["vertical_m"]
    assert pl.sigma_vertical_m < stated and 100 * stated > measured * (1 + tol)


def test_rig_sigmas_feed_the_budget(gnss_case):
    # A rig v2 that declares its swing encoder's and its antenna's sigmas: the budget's swing links and the
    # placement's fixes take them; a rig that declares none keeps the documented fallbacks.
    from dataclasses import replace as dc_replace

    from inspect_cli.placement import with_antenna_sigmas
    from inspect_cli.rig import GnssAntenna, JointSensor
    from inspect_cli.survey.placement_budget import joint_sigmas

    c = gnss_case
    a = BudgetAssumptions()
    assert joint_sigmas(c["rig"], a) == ((2.0, 0.1, 0.1, 0.1), ("assumed",) * 4)
    sensors = {
        "enc": JointSensor("enc", "swing", 0.5, "encoder"),
        "imu": JointSensor("imu", "boom", 0.05, "imu"),
    }
    rig = dc_replace(c["rig"], joint_sensors=sensors, gnss={"gnss": GnssAntenna("gnss", 0.004, 0.006)})
    assert joint_sigmas(rig, a) == ((0.5, 0.05, 0.1, 0.1), ("rig", "rig", "assumed", "assumed"))
    fx, pl = _fit(c, np.random.default_rng(5))
    dem = _plane_dem(c["T"], c["crs"])
    b0 = {x.name: x for x in placement_budget(c["rig"], c["r"], c["t"], dem, pl, c["crs"], fx).links}
    b1 = {x.name: x for x in placement_budget(rig, c["r"], c["t"], dem, pl, c["crs"], fx).links}
    s = b1["swing encoder noise"]
    assert (s.sigma, s.source) == (0.5, "stated (rig)") and b0["swing encoder noise"].source == "assumed"
    assert b1["boom IMU noise"].sigma == 0.05
    fr = with_antenna_sigmas(fx, rig, c["crs"])
    assert np.all(fr.sigma_enh[:, :2] == 0.004) and np.all(fr.sigma_enh[:, 2] == 0.006)
    np.testing.assert_array_equal(fr.sigma_heading_deg, fx.sigma_heading_deg)  # not declared: gnss.csv's
    assert with_antenna_sigmas(fx, c["rig"], c["crs"]) is fx


def test_placement_calibrated_mount_replaces_the_cad_links(gnss_case):
    # `calibrate placement` writes T_cabin_gnss with its covariance and its sources: the lever arm per axis
    # and the heading offset at those sigmas; a drive also takes the cabin frame's yaw out (its heading
    # offset is found in the rig's camera chain, docs/calibration.md), a tape alone does not.
    from inspect_cli.rig import Transform

    c = gnss_case
    fx, pl = _fit(c, np.random.default_rng(5))
    dem = _plane_dem(c["T"], c["crs"])
    C = np.diag(np.r_[np.radians([0.3, 0.3, 0.07]), 0.02, 0.02, 0.01] ** 2)

    def links(source):
        rig = c["rig"].with_transform(Transform("T_cabin_gnss", c["Tcg"], covariance=C, source=source))
        return {x.name: x for x in placement_budget(rig, c["r"], c["t"], dem, pl, c["crs"], fx).links}

    cad = {x.name: x for x in placement_budget(c["rig"], c["r"], c["t"], dem, pl, c["crs"], fx).links}
    both, tape = links("drive+tape"), links("tape")
    h = both["antenna heading offset"]
    assert (h.source, h.sigma) == ("calibrated (drive)", pytest.approx(0.07))
    # A tape alone leaves the heading offset at its CAD sigma, and says so; a drive alone the lever arm.
    assert tape["antenna heading offset"].source == "assumed CAD"
    assert tape["antenna lever arm"].source == "calibrated (tape)"
    assert links("drive")["antenna lever arm"].source == "assumed CAD"
    # The heading offset's share scales with its sigma (a linear link).
    assert h.rms_cm == pytest.approx(cad["antenna heading offset"].rms_cm * 0.07 / 0.3, rel=1e-9)
    # The taped height, 1:1 in the mean: from 2 cm to 1 cm, x and y at their 2 cm.
    lv = both["antenna lever arm"]
    assert lv.source == "calibrated (tape)" and lv.bias_cm < cad["antenna lever arm"].bias_cm
    assert lv.sigma == pytest.approx(math.sqrt((0.02**2 * 2 + 0.01**2) / 3))
    y = both["cabin frame yaw"]
    assert (y.source, y.rms_cm) == ("calibrated (drive)", 0.0) and cad["cabin frame yaw"].rms_cm > 0.1
    assert tape["cabin frame yaw"].rms_cm == cad["cabin frame yaw"].rms_cm


def test_report_shows_the_budget_beside_the_verdict(tmp_path):
    from inspect_cli.report import checks
    from inspect_cli.report.run import survey_record
    from inspect_cli.report.terminal import verdict_lines

    rig = rigs.nominal_rig()
    r, t = _readings()
    b = placement_budget(rig, r, t, _plane_dem())
    (tmp_path / "survey.json").write_text(
        json.dumps({"placement_sigma_cm": b.total_cm, "placement_budget": b.summary(), "inputs": {}})
    )
    rec = survey_record(tmp_path / "dem.tif")
    note = checks.placement_note(rec)
    assert note.startswith(f"placement sigma {b.total_cm:.2f} cm (largest: {b.largest.name}")
    assert "placement not applicable" in note
    # A CAD rig's budget is far beyond a 3 cm tolerance: the report says so.
    assert b.total_cm > 1.5 and "more than half the tolerance" in checks.placement_warning(rec, (-0.03, 0.03))
    assert checks.placement_warning(rec, (-0.5, 0.5)) is None
    assert checks.placement_note({"placement_budget": None}) is None
    summary = {
        "verdict": "pass",
        "verdict_reasons": [],
        "areas": dict.fromkeys(
            (
                "design_area_m2",
                "percent_within",
                "percent_above",
                "percent_below",
                "percent_uncertain",
                "percent_uncovered",
            ),
            0.0,
        ),
        "volumes": {"cut_m3": 0.0, "fill_m3": 0.0},
        "parameters": {"tolerance_m": [-0.03, 0.03]},
        "hotspots": {"count": 0, "list": []},
        "warnings": [],
        "report_dir": str(tmp_path),
        "survey": rec,
    }
    assert note in [ln.strip() for ln in verdict_lines(summary)]
    # The survey's mount check and the camera's place the sweep refined reach the report too.
    doc = json.loads((tmp_path / "survey.json").read_text())
    doc["mount_check"] = {"warnings": ["mount check: the visual poses ... recalibrate c2c/l2c"]}
    doc["mount_refine"] = {"applied": {"x_m": 0.0273, "y_m": -0.0531}}
    (tmp_path / "survey.json").write_text(json.dumps(doc))
    rec = survey_record(tmp_path / "dem.tif")
    assert rec["mount_warnings"] == doc["mount_check"]["warnings"]
    assert "the camera's place refined by the sweep: x +2.7 cm, y -5.3 cm" in checks.placement_note(rec)


@pytest.mark.slow
def test_as_is_error_of_a_gnss_placed_survey_against_its_budget(tiny_geo_survey):
    # One georeferenced tiny site with the simulator's GNSS error, surveyed with its true rig (so the
    # CAD links are exact): one seed is one draw of the placement error, so this only checks that the
    # as-is error is within 3 sigma of what the budget gives with the survey's own error (a few mm on
    # the tiny preset with the true rig); tests above check the GNSS part statistically.
    # The site is conftest's tiny_geo_site (smooth-slope seed 2, EPSG:3006 at ORIGIN, its survey inputs
    # those of the site without calibration captures byte for byte), surveyed once for the session.
    from inspect_cli.survey.evaluate import evaluate

    out, s = tiny_geo_survey.site, tiny_geo_survey.result
    doc = json.loads((s.out_dir / "survey.json").read_text())
    b = doc["placement_budget"]
    assert doc["placement_sigma_cm"] == pytest.approx(b["total_cm"]) and b["placement"] == "gnss"
    assert s.summary["placement_sigma_cm"] == doc["placement_sigma_cm"]
    links = {x["name"]: x for x in b["links"]}
    assert links["antenna lever arm"]["source"] == "truth" and links["tilt"]["elevation_rms_cm"] is None
    e = evaluate(s.out_dir, out / "truth" / "asbuilt.tif")
    own = 0.5  # cm: the survey's own error with the true rig, vehicle frame (test_site_coords)
    bias = math.sqrt(sum((x["bias_cm"] or 0.0) ** 2 for x in b["links"]))
    assert abs(e["mean_cm"]) < 3 * math.hypot(bias, own), (e["mean_cm"], bias)
    assert e["rmse_cm"] < 3 * math.hypot(b["total_cm"], own), (e["rmse_cm"], b["total_cm"])


def test_fixes_that_scatter_beyond_their_stated_sigma_keep_the_capped_slow_part(gnss_case, caplog):
    # A receiver that states only its precision (or an optimistic one): the fixes scatter as much as the stated
    # sigma or more, and the placement sigma must not fall to the formal millimetres: the white part taken out
    # is capped at 0.9 of the stated (gnss_white.white_taken), so sqrt(1 - 0.81) = 0.44 of it stays, and a
    # warning says so.
    import logging
    from dataclasses import replace as dc_replace

    c = gnss_case
    fx, _ = _fit(c, np.random.default_rng(7))
    optimistic = dc_replace(fx, sigma_enh=fx.sigma_enh * 0.3)
    with caplog.at_level(logging.WARNING, logger="inspect_cli.placement"):
        pl = fit_placement(optimistic, c["t"], c["r"][:, 0], 0.0, c["Tcg"], c["crs"])
    stated = pl.sigma_parts["stated"]["vertical_m"]
    assert pl.sigma_parts["white"]["vertical_m"] > stated  # the case this test is about
    assert pl.sigma_vertical_m >= math.sqrt(1 - 0.9**2) * stated
    assert any(
        "vertical white noise" in r.getMessage() and "capped" in r.getMessage() for r in caplog.records
    )
