"""The placement calibration (issue 19): the heading offset from a straight drive, the height from a tape.

The simulator's drive (simulate/drive.py) and tape on a georeferenced tiny site; tolerances from the
noise put in (the simulator's RTK figures, the tape's 1 cm). Bad input on small hand-made files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from inspect_cli.calibrate.antenna_tape import read_tape
from inspect_cli.calibrate.drive import DriveConfig, solve_drive
from inspect_cli.errors import DegenerateCaptureError, InputDataError
from inspect_cli.io.gnss import GnssFixes, write_gnss
from inspect_cli.simulate.config import GeorefConfig
from inspect_cli.simulate.drive import DRIVE_LENGTH_M, DRIVE_SPEED_M_S, TAPE_SIGMA_M

ORIGIN = (674_000.0, 6_580_000.0, 30.0, 37.0)


def _fixes(path: Path, e, n, heading, fix="rtk_fixed") -> Path:
    k = len(e)
    write_gnss(
        path,
        GnssFixes(
            path,
            np.arange(k) * 0.1,
            np.c_[e, n, np.full(k, 30.0)],
            np.asarray(heading, float),
            (fix,) * k,
            np.tile([0.014, 0.014, 0.025], (k, 1)),
            np.full(k, 0.07),
        ),
    )
    return path


@pytest.mark.parametrize(
    "case, message",
    [
        ("not_rtk", "are RTK-class"),
        ("short", "straight drive of at least"),
        ("curved", "not straight"),
        ("turning", "the heading changes"),
    ],
)
def test_bad_drives_give_one_clear_error_naming_the_file(tmp_path, case, message):
    rng = np.random.default_rng(1)
    s = np.linspace(0, 4.0, 100)
    e, n, h = s.copy(), np.zeros_like(s), np.full_like(s, 10.0)
    if case == "short":
        e = s * 0.2
    if case == "curved":
        n = s**2 / (2 * 8.0)  # an 8 m radius: 7.5 cm RMS off the best line over 4 m (L^2 / (2 R sqrt(180)))
    if case == "turning":
        h = np.linspace(0, 3.0, len(s)) + 10.0
    e = e + rng.normal(0, 0.005, len(s))
    p = _fixes(tmp_path / "gnss.csv", e, n, h, fix="single" if case == "not_rtk" else "rtk_fixed")
    with pytest.raises(DegenerateCaptureError, match=message) as err:
        solve_drive(tmp_path, None, 1.0, DriveConfig())
    assert str(p) in str(err.value)


@pytest.mark.parametrize(
    "text, message",
    [
        ("height_m: .nan\nheight_sigma_m: 0.01\n", "height_m is nan"),
        ("height_m: 3.1\n", "height_sigma_m is missing"),
        ("height_m: 3.1\nheight_sigma_m: 0\n", "must be > 0"),
        ("height_m: 3.1\nheight_sigma_m: 0.01\nx_m: 1\n", "go together"),
        ("height_m: three\nheight_sigma_m: 0.01\n", "not a number"),
        ("hieght_m: 3.1\nheight_sigma_m: 0.01\n", "unknown keys"),
    ],
)
def test_bad_tape_files(tmp_path, text, message):
    p = tmp_path / "antenna_tape.yaml"
    p.write_text(text)
    with pytest.raises(InputDataError, match=message) as err:
        read_tape(p)
    assert str(p) in str(err.value)


def test_cli_placement_help_and_bad_tape(tmp_path):
    from inspect_cli.cli.main import app

    r = CliRunner().invoke(app, ["calibrate", "placement", "--help"])
    assert r.exit_code == 0 and "--tape" in r.output
    bad = tmp_path / "tape.yaml"
    bad.write_text("height_m: .nan\nheight_sigma_m: 0.01\n")
    out = tmp_path / "rig.yaml"
    site = Path(__file__).resolve().parents[1] / "samples" / "tiny-site"
    args = ["calibrate", "placement", str(site), "--rig", str(site / "rig.yaml"), "-o", str(out)]
    r = CliRunner().invoke(app, [*args, "--tape", str(bad)])
    assert r.exit_code == 1 and "Traceback" not in r.output and not out.exists()
    assert str(bad) in " ".join(r.output.split()) and "height_m is nan" in r.output
    # A vehicle-frame site without drive capture or GNSS antenna: one message naming the rig.
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 1 and "T_cabin_gnss" in r.output and not out.exists()


@pytest.fixture(scope="module")
def drive_site(tiny_geo_site):
    """A georeferenced tiny site (seed 2) with its calibration captures, the drive and the tape among them:
    conftest's tiny_geo_site (smooth-slope, EPSG:3006 at ORIGIN), shared with the site-coordinate tests."""
    meta = yaml.safe_load((tiny_geo_site / "site.yaml").read_text())["simulated"]
    assert meta["seed"] == 2 and meta["georef"]["site_origin"] == list(ORIGIN)
    return tiny_geo_site


def _cad_rig(site: Path):
    from inspect_cli.rig import load_rig
    from inspect_cli.simulate import rigs

    # The true rig's camera chain with the antenna at its CAD mount: what the placement calibration fixes.
    return rigs.with_gnss(load_rig(site / "truth" / "rig.yaml"), rigs.nominal_T_cabin_gnss(), "nominal")


def _heading_tolerance_deg() -> float:
    """3 sigma of the drive's heading offset from the noise the simulator puts in."""
    geo = GeorefConfig("EPSG:3006", ORIGIN)
    # The noise put in. Course: 1 cm white per fix across the line, the fixes spread over the 4 m drive
    # (standing 1 s at each end), sigma = white / sqrt(sum s^2); the bias walk drifts
    # std * sqrt(T / period) over the T = 12 s of fixes, a slope of that over the length.
    t = -geo.gnss_margin_s + np.arange(121) / geo.gnss_rate_hz
    s = np.clip(t, 0, DRIVE_LENGTH_M / DRIVE_SPEED_M_S) * DRIVE_SPEED_M_S
    s_course = geo.gnss_white_horizontal_m / math.sqrt(np.sum((s - s.mean()) ** 2))
    s_drift = geo.gnss_bias_horizontal_m * math.sqrt(12.0 / geo.gnss_bias_period_s) / DRIVE_LENGTH_M
    # Heading: its bias does not average (0.05 deg after 300 s of walk), its white noise does over 121 fixes.
    s_head = math.radians(math.hypot(geo.gnss_bias_heading_deg, geo.gnss_white_heading_deg / math.sqrt(121)))
    # Cameras: 0.1 px of tracking at 2 DN noise, pairs 1 m apart at ~6 m depth, f 225 px, ~300 tracks:
    # 0.1 x 6 / sqrt(150) / 225 = 0.01 deg a pair; 0.05 deg also holds the boom IMU's 0.1 deg per reading
    # through the camera's tilt.
    s_cam = math.radians(0.05)
    return 3 * math.degrees(math.sqrt(s_course**2 + s_drift**2 + s_head**2 + s_cam**2))


@pytest.mark.slow
def test_drive_and_tape_recover_the_truth(drive_site, tmp_path):
    from inspect_cli.calibrate import placement as cal
    from inspect_cli.rig import load_rig
    from inspect_cli.site import load_site

    site = load_site(drive_site)
    truth = yaml.safe_load((drive_site / "truth" / "drive.yaml").read_text())
    res = cal.run(site.calibration_dir, _cad_rig(drive_site), site.site_crs, out_rig=tmp_path / "rig.yaml")
    d = res.drive
    tol = _heading_tolerance_deg()
    err_h = d.heading_offset_deg - truth["heading_offset_deg"]
    print(
        f"heading offset error {err_h:+.4f} deg (tolerance {tol:.3f}; stated {d.heading_offset_sigma_deg:.3f})"
    )
    assert abs(err_h) < tol
    # The stated sigma is of the same size as the derived one (a-posteriori parts: within a factor 2).
    assert 0.5 < d.heading_offset_sigma_deg / (tol / 3) < 2.0
    # The swing offset the cameras see carries the readings' 2 deg noise over 9 frames.
    assert abs(d.swing_offset_deg - truth["swing_offset_deg"]) < 3 * math.hypot(2.0 / 3, 0.05)
    # The tape: the true height plus 1 cm of noise; calibrate placement writes it as it is.
    rig = load_rig(tmp_path / "rig.yaml")
    T = rig.T("T_cabin_gnss")
    err_z = T[2, 3] - truth["antenna_height_m"]
    print(f"antenna height error {100 * err_z:+.2f} cm (tape sigma {100 * TAPE_SIGMA_M:g} cm)")
    assert abs(err_z) < 3 * TAPE_SIGMA_M and T[2, 3] == pytest.approx(truth["antenna_height_taped_m"])
    tr = rig.transforms["T_cabin_gnss"]
    assert tr.source == "drive+tape"
    C = np.asarray(tr.covariance)
    assert math.degrees(math.sqrt(C[2, 2])) == pytest.approx(d.heading_offset_sigma_deg)
    assert math.sqrt(C[5, 5]) == pytest.approx(TAPE_SIGMA_M) and math.sqrt(C[3, 3]) == cal.CAD_LEVER_ARM_M


@pytest.mark.slow
def test_calibrated_placement_lowers_the_as_is_mean(drive_site, tmp_path):
    # The same tiny survey placed twice by GNSS: with the CAD antenna mount and with the calibrated one.
    # What the mount moves is the mean: its height 1:1, its heading offset as a cross-slope tilt.
    from inspect_cli import prior as prior_stage
    from inspect_cli.calibrate import placement as cal
    from inspect_cli.site import load_site
    from inspect_cli.survey.evaluate import evaluate
    from inspect_cli.survey.run import run as survey_run

    site = load_site(drive_site)
    truth = yaml.safe_load((drive_site / "truth" / "drive.yaml").read_text())
    cad = _cad_rig(drive_site)
    calibrated = cal.run(site.calibration_dir, cad, site.site_crs).rig
    # The CAD mount's height error (from truth, not from a survey) is what the mean should lose.
    cad_dz = truth["antenna_height_m"] - cad.T("T_cabin_gnss")[2, 3]
    assert abs(cad_dz) > 2 * TAPE_SIGMA_M, "seed 2's CAD height error must exceed the tape's noise"
    p = prior_stage.run(site, cad, prior_stage.PriorConfig(), tmp_path / "prior.tif")
    means, budgets = {}, {}
    for name, rig in (("cad", cad), ("calibrated", calibrated)):
        survey_run(site, rig, p.paths[0], tmp_path / name)
        means[name] = evaluate(tmp_path / name, drive_site / "truth" / "asbuilt.tif")["mean_cm"]
        doc = json.loads((tmp_path / name / "survey.json").read_text())
        budgets[name] = {x["name"]: x for x in doc["placement_budget"]["links"]}
    print(f"as-is mean: CAD {means['cad']:+.2f} cm, calibrated {means['calibrated']:+.2f} cm")
    # Both surveys share everything but the mount: the mean moves by the mount's change. A higher antenna
    # on the cabin puts the fitted vehicle, and the survey, lower by as much (1:1). The heading offset's
    # change turns the survey about the vehicle's vertical: on a 25 deg slope a turn w moves a cell at
    # lateral distance y by tan(25) w y, whose mean over the ROI is at most tan(25) |w| mean|y|; and the
    # two site-grid resamplings differ by a few mm.
    shift = means["calibrated"] - means["cad"]
    change = 100 * (calibrated.T("T_cabin_gnss")[2, 3] - cad.T("T_cabin_gnss")[2, 3])
    roi = site.roi_vehicle_m
    w = math.radians(abs(res_h := (truth["heading_offset_deg"] - 90.0))) + math.radians(0.25)
    bound = 100 * math.tan(math.radians(25)) * w * (max(abs(roi[2]), abs(roi[3])) / 2) + 0.3
    print(
        f"mean shift {shift:+.2f} cm against -{change:.2f} cm (bound {bound:.2f}; CAD heading error {res_h:+.2f})"
    )
    assert abs(shift + change) < bound, (shift, change, bound)
    assert abs(means["calibrated"]) < abs(means["cad"])
    # The budget takes the calibrated sigmas instead of the CAD assumptions; the sweep's fit then estimates
    # the lever arm's x, y and the heading offset with them as priors (placement_mount.py).
    lv, hd = budgets["calibrated"]["antenna lever arm"], budgets["calibrated"]["antenna heading offset"]
    assert lv["source"] == "fitted (sweep); height calibrated (tape)"
    assert hd["source"] == "fitted (sweep); prior calibrated (drive)" and hd["sigma"] < 0.3
    assert budgets["cad"]["antenna lever arm"]["source"] == "fitted (sweep); height assumed CAD"
    assert lv["bias_cm"] < budgets["cad"]["antenna lever arm"]["bias_cm"]


@pytest.mark.slow
def test_calibrate_all_runs_the_placement_after_the_camera_chain(drive_site, tmp_path):
    # `calibrate all` on a site with a drive capture and a tape: the placement step runs last, against the
    # camera chain c2c/l2c/s2v calibrated, and its result is in the rig, the report and the summary.
    from inspect_cli.calibrate.api import run_all
    from inspect_cli.rig import load_rig

    truth = yaml.safe_load((drive_site / "truth" / "drive.yaml").read_text())
    res = run_all(drive_site, tmp_path / "rig.yaml", tmp_path / "report")
    assert res.plan["placement"] == {"ran": True, "why": None}
    assert (tmp_path / "report" / "placement.json").is_file()
    rig = load_rig(tmp_path / "rig.yaml")
    tr = rig.transforms["T_cabin_gnss"]
    assert tr.source == "drive+tape"
    assert rig.T("T_cabin_gnss")[2, 3] == pytest.approx(truth["antenna_height_taped_m"])
    # The calibrated chain is not the true one: its own errors (s2v's boom axis, about 0.02 deg on tiny:
    # docs/benchmarks/calibration.md) add to the drive's noise, well inside 0.1 deg more.
    err = res.placement.drive.heading_offset_deg - truth["heading_offset_deg"]
    assert abs(err) < _heading_tolerance_deg() + 0.1
    assert res.summary()["placement"]["sigmas"]["calibrated"]["heading_offset"] == "calibrated"


def test_calibrate_all_checks_the_placement_inputs_before_any_work(tmp_path):
    # `calibrate all` asks calibrate.placement.unavailable before c2c: a tape for another antenna or a
    # drive gnss.csv that is not one is an error naming the file then, not after minutes of calibration.
    from inspect_cli.calibrate import placement as cal
    from inspect_cli.rig import load_rig
    from inspect_cli.simulate import rigs

    sample = Path(__file__).resolve().parents[1] / "samples" / "tiny-site" / "truth" / "rig.yaml"
    rig = rigs.with_gnss(load_rig(sample), rigs.nominal_T_cabin_gnss(), "nominal")
    cdir = tmp_path / "calibration"
    cdir.mkdir()
    assert "no drive capture" in cal.unavailable(cdir, rig, "EPSG:3006")
    (cdir / cal.TAPE_FILE).write_text("height_m: 2.9\nheight_sigma_m: 0.01\n")
    assert "no GNSS antenna" in cal.unavailable(cdir, load_rig(sample), "EPSG:3006")
    (cdir / cal.TAPE_FILE).write_text("antenna: gnss_aux\nheight_m: 2.9\nheight_sigma_m: 0.01\n")
    with pytest.raises(InputDataError, match="gnss_aux"):
        cal.unavailable(cdir, rig, "EPSG:3006")
    (cdir / cal.TAPE_FILE).write_text("height_m: 2.9\nheight_sigma_m: 0.01\n")
    assert cal.unavailable(cdir, rig, "EPSG:3006") is None
    assert "no crs" in cal.unavailable(cdir, rig, None)
    (cdir / "drive").mkdir()
    (cdir / "drive" / "gnss.csv").write_text("garbage\n")
    with pytest.raises(InputDataError, match="gnss.csv"):
        cal.unavailable(cdir, rig, "EPSG:3006")


@pytest.mark.slow
def test_the_drive_takes_the_heading_sigma_the_rig_declares(drive_site):
    from dataclasses import replace

    from inspect_cli.calibrate.drive import solve_drive
    from inspect_cli.rig import GnssAntenna

    rig = _cad_rig(drive_site)
    base = solve_drive(drive_site / "calibration" / "drive", rig, 1.0)
    # A receiver whose heading the rig declares at 0.5 deg: most of it does not average over the drive
    # (the headings' own scatter is the simulator's 0.05 deg white noise), so the baseline's part of the
    # stated sigma is ~0.5 deg instead of gnss.csv's ~0.05.
    loud = replace(rig, gnss={"gnss": GnssAntenna("gnss", heading_sigma_deg=0.5)})
    d = solve_drive(drive_site / "calibration" / "drive", loud, 1.0)
    assert base.sigmas_deg["heading"] < 0.2 and d.sigmas_deg["heading"] == pytest.approx(0.5, rel=0.02)
    assert d.heading_offset_deg == pytest.approx(base.heading_offset_deg, abs=1e-9)
