"""Control points through the survey (issue 19): the simulator's truth/control.csv, `inspect survey
--control` in site coordinates and in the vehicle frame, and the report refusing them as checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from inspect_cli.cli.main import app
from inspect_cli.io.control_points import read_control
from inspect_cli.io.dem import Dem, Grid, read_dem, write_dem
from inspect_cli.simulate.control import POINTS, SIGMA_M


def cli(*args: str):
    return CliRunner().invoke(app, ["-q", *map(str, args)])


def test_simulated_control_points(tiny_site_no_calibration):
    site = tiny_site_no_calibration
    c = read_control(site / "truth" / "control.csv")
    assert len(c) == POINTS and c.names[0] == "CP01" and np.all(c.sigma_m == SIGMA_M)
    truth = read_dem(site / "truth" / "asbuilt.tif")
    dz = c.xyz[:, 2] - truth.grid.sample(truth.elevation.astype(float), c.xyz[:, 0], c.xyz[:, 1])
    # Heights are the truth's plus 1 cm noise (the truth DEM is bilinear on a 2 cm terrain grid: ~mm).
    assert np.all(np.abs(dz) < 4 * SIGMA_M) and 0.5 * SIGMA_M < np.std(dz) < 1.6 * SIGMA_M
    # Farthest-point order: the first two are the ends of the seen band (the sweep's arc, ~8 m at the tiny
    # preset), the third is off the line between them (the band is ~2 m wide, 0.5 m of it inset on each
    # side), and no two points coincide.
    a, b, d = c.xyz[:3, :2]
    u, v = b - a, d - a
    assert np.hypot(*u) > 5.0
    assert abs(u[0] * v[1] - u[1] * v[0]) / np.hypot(*u) > 0.3
    gaps = np.hypot(*(c.xyz[:, None, :2] - c.xyz[None, :, :2]).transpose(2, 0, 1))
    assert gaps[~np.eye(POINTS, dtype=bool)].min() > 0.2


def test_survey_control_bad_input(tiny_site_no_calibration, tmp_path):
    # Bad control files are refused before the survey's work, naming the flag and the file.
    site = tiny_site_no_calibration
    prior = tmp_path / "prior.tif"
    write_dem(prior, Dem(Grid(3.0, -7.0, 0.1, 70, 140), {"elevation": np.zeros((140, 70), np.float32)}))
    bad = tmp_path / "c.csv"
    bad.write_text("x,y\n1,2\n")
    base = ["survey", site, "--rig", site / "truth" / "rig.yaml", "--prior", prior, "-o", tmp_path / "o"]
    r = cli(*base, "--control", bad)
    assert r.exit_code == 1 and "--control: control points" in r.output and "no column for z" in r.output
    bad.write_text("1,5,0,1\n2,6,1,1\n3,7,2,1\n")
    r = cli(*base, "--control", bad)
    assert r.exit_code == 1 and "no header row" in r.output and "column order" in r.output
    r = cli(*base, "--control-columns", "PNEZ")
    assert r.exit_code == 1 and "give the file too" in r.output
    bad.write_text("x,y,z\n5,0,1\n6,1,1\n")
    r = cli(*base, "--control", bad)
    assert r.exit_code == 1 and "at least 3" in r.output
    r = cli(*base, "--control", tmp_path / "none.csv")
    assert r.exit_code == 1 and "file not found" in r.output
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def geo_gnss(tiny_geo_survey):
    """The tiny smooth-slope site of seed 2 in EPSG:3006, placed by its simulated GNSS (with its errors),
    its prior, and its survey without control points: conftest's tiny_geo_survey (the site's calibration
    captures, which it has for other tests, do not reach the survey)."""
    return tiny_geo_survey.site, tiny_geo_survey.prior, tiny_geo_survey.result.out_dir


@pytest.mark.slow
def test_survey_with_control_in_site_coordinates(geo_gnss, tmp_path):
    site, prior, plain = geo_gnss
    ctrl = site / "truth" / "control.csv"
    out = tmp_path / "ctrl"
    r = cli(
        "survey",
        site,
        "--rig",
        site / "truth" / "rig.yaml",
        "--prior",
        prior,
        "-o",
        out,
        "--control",
        ctrl,
        "--json",
    )
    assert r.exit_code == 0, r.output
    s = json.loads((out / "survey.json").read_text())
    c = s["control"]
    assert c["applied"] and c["file"] == str(ctrl) and len(c["sha256"]) == 64
    assert c["frame"].startswith("site coordinates (EPSG:3006")
    assert {"t_z", "omega_x", "omega_y"} <= set(c["fitted"]) and set(c["fitted"]) | set(c["held"]) == {
        "t_z",
        "omega_x",
        "omega_y",
        "t_x",
        "t_y",
        "omega_z",
    }
    assert all(k in c["parameters"]["t_z"] for k in ("value_cm", "sigma_cm"))
    # The simulator sets its points inside what both cameras see (inset 0.5 m): nearly all are on the DEM
    # (18-20 of 20 on the standard sites, simulate/control.py).
    assert c["points_used"] >= 18 and not c["outliers"]
    assert s["placement"]["corrected_by_control"] is True
    # The points' own residuals: after, about their 1 cm noise plus the survey's own few mm.
    assert c["rms_after_cm"] < 1.5 and c["rms_after_cm"] < c["rms_before_cm"]

    def as_is(d):
        r = cli("evaluate", d, "--reference", site / "truth" / "asbuilt.tif", "--json")
        assert r.exit_code == 0, r.output
        return json.loads(r.stdout)

    before, after = as_is(plain), as_is(out)
    # The GNSS placement's error (about 1.2 cm of mean on this seed, its stated vertical sigma ~2 cm) is
    # taken out to what ~17 points of 1 cm determine: c["parameters"]["t_z"]["sigma_cm"] ~0.3 cm.
    assert abs(after["mean_cm"]) < 3 * c["parameters"]["t_z"]["sigma_cm"] + 0.2
    assert abs(after["mean_cm"]) < abs(before["mean_cm"]) and after["median_abs_cm"] < before["median_abs_cm"]
    assert after["std_cm"] < before["std_cm"] + 0.1  # the tilt makes the shape no worse

    # The report states the control fit's sigma beside the verdict and in the budget's appendix.
    design = site / "design" / "design.xml"
    r = cli("report", out, "--design", design, "-o", tmp_path / "rep-ok", "--json")
    assert r.exit_code == 0, r.output
    html = next((tmp_path / "rep-ok").glob("*.html")).read_text()
    assert f"corrected to {c['points_used']} control points" in html
    # ... and lists every point with how the fit took it (marked on the map too), as survey.json has them.
    rep = json.loads((tmp_path / "rep-ok" / "summary.json").read_text())["survey"]["control"]
    assert [p["name"] for p in rep["points"]] == [p["name"] for p in c["points"]]
    assert [p["status"] for p in rep["points"]] == [p["status"] for p in c["points"]]
    section = html[html.index('<section id="control">') :].split("</section>")[0]
    shown = {"used": "fitted", "outlier": "outlier, left out", "off_area": "off the survey"}
    for p in c["points"]:
        assert f'<td class="l">{p["name"]}</td>' in section and shown[p["status"]] in section
    assert f"{c['points_used']} of {len(c['points'])} used" in section
    # The control points are not checkpoints: the report refuses them (by name and by place).
    r = cli("report", out, "--design", design, "--checkpoints", ctrl, "-o", tmp_path / "rep")
    assert r.exit_code == 1 and "control points the survey was adjusted to" in r.output, r.output
    moved = tmp_path / "cp.csv"
    rows = ctrl.read_text().splitlines()
    moved.write_text(
        "\n".join([rows[0]] + [f"X{i}," + ",".join(row.split(",")[1:]) for i, row in enumerate(rows[1:4])])
        + "\n"
    )
    r = cli("report", out, "--design", design, "--checkpoints", moved, "-o", tmp_path / "rep")
    assert r.exit_code == 1 and "X0 (control point CP01)" in r.output, r.output


@pytest.mark.slow
def test_single_view_survey_with_control_in_the_vehicle_frame(tiny_site_no_calibration, geo_gnss, tmp_path):
    # A vehicle-frame site: control points in the vehicle frame. The single view is placed by one frame's
    # readings (its swing encoder error whole), which the control points take out.
    from inspect_cli import prior as prior_stage
    from inspect_cli.rig import load_rig

    site = tiny_site_no_calibration
    rig = site / "truth" / "rig.yaml"
    p = prior_stage.run(site, load_rig(rig), prior_stage.PriorConfig(), tmp_path / "prior.tif").paths[0]
    # As Civil 3D exports points: no header, point, northing, easting, elevation, description; spaces.
    c0 = read_control(site / "truth" / "control.csv")
    ctrl = tmp_path / "control.txt"
    ctrl.write_text(
        "".join(f"{n} {y:.4f} {x:.4f} {z:.4f} grade\n" for n, (x, y, z) in zip(c0.names, c0.xyz, strict=True))
    )
    args = ["survey", site, "--rig", rig, "--prior", p, "--method", "single-view"]
    assert cli(*args, "-o", tmp_path / "a").exit_code == 0
    r = cli(*args, "-o", tmp_path / "b", "--control", ctrl, "--control-columns", "PNEZD")
    assert r.exit_code == 0, r.output
    c = json.loads((tmp_path / "b" / "survey.json").read_text())["control"]
    assert c["frame"] == "vehicle frame (m)"
    assert [q["name"] for q in c["points"]] == list(c0.names)
    assert np.allclose([[q["x"], q["y"], q["z"]] for q in c["points"]], c0.xyz, atol=1e-4)
    # The single view's error is mostly its shape (SGBM: ~3 cm std on the tiny preset), so the fit is
    # noisy: applied or not, the points' own residuals say which, and nothing is made worse at them.
    if c["applied"]:
        assert c["rms_after_cm"] < c["rms_before_cm"]
    else:
        assert c["reason"] and c["rms_after_cm"] == pytest.approx(c["rms_before_cm"])


def test_a_job_refuses_control(tmp_path):
    job = tmp_path / "job"
    job.mkdir()
    (job / "site.yaml").write_text("kind: job\nname: j\nstations: [a, b]\n")
    r = cli("survey", job, "-o", tmp_path / "o", "--control", tmp_path / "c.csv")
    assert r.exit_code == 1 and "--control adjusts one site's survey" in r.output, r.output
