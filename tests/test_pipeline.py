"""`pipeline.run` (`inspect run`) and `pipeline.run_demo` (`inspect demo`): the stages chained by their typed results."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from inspect_cli import pipeline
from inspect_cli.cli.main import app
from inspect_cli.io.dem import read_dem
from inspect_cli.rig import load_rig

runner = CliRunner()


def test_run_with_a_rig_equals_the_stages_one_by_one(
    tiny_site_no_calibration, tiny_prior, tiny_survey, tmp_path
):
    # With a rig, `inspect run` reads no calibration captures: the tiny site without them, whose prior and
    # survey made one stage at a time (as the commands do) are conftest's session fixtures.
    site_dir = tiny_site_no_calibration
    rig = site_dir / "truth" / "rig.yaml"
    r = pipeline.run(site_dir, tmp_path / "out", rig=rig)
    assert r.calibration is None and r.rig_path == rig
    assert set(r.outputs) == {"prior", "survey", "report"}
    assert (r.out_dir / "report" / "report.html").is_file()
    assert r.report.verdict in ("pass", "fail", "inconclusive")
    # survey.json records what it was made from, and the report names it (by content, not file times).
    import hashlib

    inputs = r.survey.summary["inputs"]
    assert inputs["rig"]["sha256"] == hashlib.sha256(rig.read_bytes()).hexdigest()
    assert inputs["prior"]["sha256"] == hashlib.sha256((r.out_dir / "prior.tif").read_bytes()).hexdigest()
    assert inputs["rig"]["sha256"] in (r.out_dir / "report" / "report.html").read_text()
    # The same stages called one at a time, as the commands do, give the same prior and DEM to the bit.
    s = tiny_survey
    p, q = read_dem(r.out_dir / "prior.tif"), read_dem(tiny_prior)
    np.testing.assert_array_equal(p.elevation, q.elevation)
    a, b = read_dem(r.out_dir / "survey" / "dem.tif"), read_dem(s.out_dir / "dem.tif")
    np.testing.assert_array_equal(a.elevation, b.elevation)
    assert r.survey.summary["tracks"] == s.summary["tracks"]


def test_run_without_design_skips_the_report(tiny_site, tmp_path):
    site = tmp_path / "site"
    shutil.copytree(tiny_site, site, ignore=shutil.ignore_patterns("calibration", "design"))
    # With the site's control points: `inspect run` passes them to the survey (a vehicle-frame site).
    ctrl = site / "truth" / "control.csv"
    r = pipeline.run(site, tmp_path / "out", rig=site / "truth" / "rig.yaml", control=ctrl)
    assert r.report is None and "report" not in r.outputs
    assert (r.out_dir / "survey" / "dem.tif").is_file()
    c = r.survey.summary["control"]
    assert c["file"] == str(ctrl) and c["points_used"] >= 3


def test_run_reads_its_point_files_before_any_work(tiny_site, tmp_path, monkeypatch):
    """A bad control file, or checkpoints that are control points, stop `inspect run` before it calibrates."""
    from inspect_cli.calibrate import api

    monkeypatch.setattr(api, "run_all", lambda *a, **k: pytest.fail("calibrated before reading the points"))
    ctrl = tiny_site / "truth" / "control.csv"
    res = runner.invoke(
        app, ["run", str(tiny_site), "-o", str(tmp_path / "o"), "--control", str(tmp_path / "no.csv")]
    )
    assert res.exit_code == 1 and "no.csv: file not found" in res.output, res.output
    res = runner.invoke(
        app, ["run", str(tiny_site), "-o", str(tmp_path / "o"), "--checkpoint-columns", "PNEZ"]
    )
    assert (
        res.exit_code == 1 and "--checkpoint-columns names the columns of a --checkpoints file" in res.output
    )
    # Three control rows renamed: still control points by their place (within 1 cm).
    rows = ctrl.read_text().splitlines()
    cp = tmp_path / "cp.csv"
    cp.write_text(
        "\n".join([rows[0]] + [f"K{i}," + ",".join(r.split(",")[1:]) for i, r in enumerate(rows[1:4])])
    )
    res = runner.invoke(
        app,
        ["run", str(tiny_site), "-o", str(tmp_path / "o"), "--control", str(ctrl), "--checkpoints", str(cp)],
    )
    assert res.exit_code == 1 and "K0 (control point CP01)" in res.output, res.output
    assert not (tmp_path / "o").exists()


def test_run_cli_bad_inputs(tiny_site, tmp_path):
    (tmp_path / "out").mkdir()
    res = runner.invoke(app, ["run", str(tiny_site), "-o", str(tmp_path / "out")])
    assert res.exit_code == 1 and "exists" in res.output
    res = runner.invoke(app, ["run", str(tiny_site), "-o", str(tiny_site), "--force"])
    assert res.exit_code == 1 and "holds the site" in res.output
    res = runner.invoke(
        app, ["run", str(tiny_site), "-o", str(tmp_path / "o2"), "--rig", str(tmp_path / "no.yaml")]
    )
    assert res.exit_code == 1 and "no.yaml" in res.output
    assert not (tmp_path / "o2").exists()


def test_run_help():
    res = runner.invoke(app, ["run", "--help"])
    assert res.exit_code == 0 and "--rig" in res.output and "--design" in res.output


@pytest.mark.slow
def test_demo_simulates_calibrates_and_reports(tmp_path):
    res = runner.invoke(app, ["demo", "-o", str(tmp_path / "demo"), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["calibrate"].endswith("rig.yaml") and out["report"].endswith("report.html")
    # The demo calibrates from the simulated captures: the stereo baseline it finds is the true one
    # within 3 sigma of the covariance c2c states for it (rotation then translation, rad and m).
    rig = load_rig(out["calibrate"])
    truth = load_rig(tmp_path / "demo" / "site" / "truth" / "rig.yaml")
    d = rig.T("T_right_left")[:3, 3] - truth.T("T_right_left")[:3, 3]
    sigma_m = np.sqrt(np.diag(np.asarray(rig.transforms["T_right_left"].covariance)))[3:]
    assert np.all(np.abs(d) < 3 * sigma_m)
    summary = json.loads((tmp_path / "demo" / "inspect" / "report" / "summary.json").read_text())
    assert summary["verdict"] in ("pass", "fail", "inconclusive")


def test_demo_of_a_rig_without_lidar_surveys_from_the_design(tmp_path):
    """`inspect demo --rig-kind stereo-only`: no prior stage, the design is the survey's (guess) prior, and the
    survey and the report say the placement is at CAD quality (no LiDAR to calibrate the camera's mount by)."""
    r = runner.invoke(app, ["-q", "demo", "-o", str(tmp_path / "d"), "--rig-kind", "stereo-only", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert "prior" not in out and "prior_s" not in out and out["verdict"] in ("pass", "fail", "inconclusive")
    s = json.loads((tmp_path / "d" / "inspect" / "survey" / "survey.json").read_text())
    assert s["prior"]["kind"] == "guess" and s["prior"]["why"] == "a design"
    assert s["inputs"]["prior"]["path"].endswith("design.xml")
    assert "has no LiDAR" in s["placement_note"] and "CAD quality" in s["placement_note"]
    rep = json.loads((tmp_path / "d" / "inspect" / "report" / "summary.json").read_text())
    assert any("has no LiDAR" in w for w in rep["warnings"])
    # the same site's own rig with the design missing: nothing to make a prior from, said before any work
    site = tmp_path / "d" / "site"
    shutil.rmtree(site / "design")
    (tmp_path / "again").mkdir()
    (tmp_path / "again" / "kept.txt").write_text("last run")
    with pytest.raises(pipeline.InputDataError, match="has no LiDAR.*design"):
        pipeline.run(site, tmp_path / "again", rig=site / "rig.yaml", force=True)
    assert (tmp_path / "again" / "kept.txt").is_file()  # said before OUT was replaced
