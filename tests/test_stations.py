"""Several stations, one cut (issue 15): `inspect simulate --stations`, the job folder, `inspect survey JOB`.

A 2-station tiny job in EPSG:3006: station-02 stands 8 m along station-01's vehicle y axis, on the
same landscape. Its truth DEMs are the same ground where they overlap (to float precision, the
landscape's own cells); both stations are surveyed with the true rig and merged, and the merge must
see their overlap and be as good as either station against the whole cut's truth.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from inspect_cli.errors import InputDataError, ParameterError, SchemaError
from inspect_cli.io.dem import read_dem
from inspect_cli.job import is_job, load_job

CRS = "EPSG:3006"
ORIGIN = (674_000.0, 6_580_000.0, 100.0, 30.0)
STEP_M = 8.0

PLAIN_TINY_DIGEST = "1706375637813e33159d29048c4f0aad9aa0e2ed2a6bc3f54bd15e128e2a36f5"
"""Every file of `inspect simulate` tiny seed 0 (smooth-slope, calibration), by the code before stations."""
GEOREF_TINY_DIGEST = "cd6638fe285fc5aafe0636324c424fcfa5c0af3bae09585e940d17554e0a30fa"
"""The same with --crs EPSG:3006 --site-origin 674000,6580000,100,30."""


ADDED_SINCE = {"truth/control.csv"}
"""Files the simulator writes since the digests were taken (issue 19's control points, drawn from their
own seed stream): left out, so that the digests still show every other file byte-identical."""


def digest(root: Path) -> str:
    h = hashlib.sha256()
    for d, _, files in sorted(os.walk(root)):
        for f in sorted(files):
            p = os.path.join(d, f)
            if os.path.relpath(p, root) in ADDED_SINCE:
                continue
            h.update(os.path.relpath(p, root).encode())
            h.update(hashlib.sha256(Path(p).read_bytes()).digest())
    return h.hexdigest()


@pytest.fixture(scope="module")
def job(tmp_path_factory) -> Path:
    from inspect_cli.simulate.config import config_for, georef_for
    from inspect_cli.simulate.stations import simulate_job

    out = tmp_path_factory.mktemp("job") / "job"
    r = simulate_job(out, config_for("smooth-slope", "tiny", 0), 2, georef_for(CRS, ORIGIN), step_m=STEP_M)
    assert [s.root.name for s in r.stations] == ["station-01", "station-02"]
    return out


@pytest.fixture(scope="module")
def surveyed(job, tmp_path_factory):
    from inspect_cli.survey.job import survey_job

    out = tmp_path_factory.mktemp("job-survey") / "out"
    r = survey_job(job, out, rig=job / "station-01" / "truth" / "rig.yaml", workers=2)
    return r


def test_plain_site_is_byte_identical(tiny_site, tmp_path):
    from inspect_cli.simulate.config import config_for, georef_for
    from inspect_cli.simulate.run import simulate

    assert digest(tiny_site) == PLAIN_TINY_DIGEST
    simulate(tmp_path / "geo", config_for("smooth-slope", "tiny", 0), georef=georef_for(CRS, ORIGIN))
    assert digest(tmp_path / "geo") == GEOREF_TINY_DIGEST


def test_job_folder(job):
    from inspect_cli.site import load_site

    assert is_job(job) and not is_job(job / "station-01")
    j = load_job(job)
    assert j.stations == ("station-01", "station-02") and j.crs == CRS
    assert j.design_path.is_file() and (job / "truth" / "asbuilt.tif").is_file()
    sites = [load_site(d) for d in j.station_dirs]
    assert all(s.crs == CRS and s.gnss_csv.is_file() for s in sites)
    # Calibration captures in station-01 only; one machine: the same true rig everywhere.
    assert any((job / "station-01" / "calibration").iterdir())
    assert not any((job / "station-02" / "calibration").iterdir())
    rigs = [(d / "truth" / "rig.yaml").read_text() for d in j.station_dirs]
    assert rigs[0] == rigs[1]
    truth = [yaml.safe_load((d / "truth" / "placement.yaml").read_text()) for d in j.station_dirs]
    T1, T2 = (np.array(t["T_site_vehicle"]) for t in truth)
    np.testing.assert_allclose(T2[:3, :3], T1[:3, :3], atol=1e-12)
    np.testing.assert_allclose(T2[:3, 3] - T1[:3, 3], STEP_M * T1[:3, 1], atol=1e-6)
    np.testing.assert_allclose(truth[0]["T_cabin_gnss"], truth[1]["T_cabin_gnss"])
    # Each station its own noise: the first frames differ although both look at the same kind of ground.
    a, b = ((d / "survey" / "left" / "000000.png").read_bytes() for d in j.station_dirs)
    assert a != b


def test_stations_see_the_same_ground(job):
    a, b = (read_dem(job / s / "truth" / "asbuilt.tif") for s in ("station-01", "station-02"))
    X, Y = b.grid.centers()
    za = a.grid.sample(a.elevation, X.ravel(), Y.ravel())
    zb = b.elevation.ravel()
    both = np.isfinite(za) & np.isfinite(zb)
    # The windows overlap by 18 - 8 = 10 m along y over the 15 m of x (rotated into north-up grids).
    assert both.sum() * b.grid.cell_m**2 > 100.0
    d = np.abs(za[both] - zb[both])
    # Same cells of one landscape: equal but for the resampling's nearest-cell fallback at the window edges.
    assert np.mean(d < 1e-6) > 0.99


def test_survey_job_merges(job, surveyed):
    from inspect_cli.report.run import run as report_run
    from inspect_cli.survey.evaluate import evaluate

    out = surveyed.out_dir
    doc = json.loads((out / "job.json").read_text())
    assert doc["surveyed"] == ["station-01", "station-02"] and doc["failed"] == []
    assert all((out / "stations" / s / "dem.tif").is_file() for s in doc["surveyed"])
    assert all((out / "priors" / f"{s}.tif").is_file() for s in doc["surveyed"])
    merge = json.loads((out / "merge.json").read_text())
    (o,) = merge["overlaps"]
    assert o["used"] and o["area_m2"] > 1.0
    assert merge["shared_cells"] > 0
    assert all(Path(s["survey"]).parent == out / "stations" for s in merge["stations"])
    merged = evaluate(out, job / "truth" / "asbuilt.tif")
    single = [evaluate(out / "stations" / s, job / s / "truth" / "asbuilt.tif") for s in doc["surveyed"]]
    # The merge covers both stations and is as good as either: the error of a tiny station is its
    # placement's (site.yaml sigma 2 cm horizontal, 3 cm vertical, GNSS-refined) plus its cells' noise.
    assert merged["count"] > max(s["count"] for s in single)
    assert merged["rmse_cm"] < 1.5 * max(s["rmse_cm"] for s in single)
    assert merged["aligned"]["rmse_cm"] < 1.5 * max(s["aligned"]["rmse_cm"] for s in single)
    # OUT reads as one survey.
    rep = report_run(out, load_job(job).design_path, out.parent / "report")
    assert (rep.out_dir / "report.html").is_file()


def test_failed_station_is_reported_and_the_rest_merged(job, surveyed, tmp_path):
    from inspect_cli.survey.job import survey_job

    broken = tmp_path / "job"
    shutil.copytree(job, broken)
    for f in (broken / "station-02" / "survey" / "left").iterdir():
        f.unlink()
    out = tmp_path / "out"
    r = survey_job(
        broken,
        out,
        rig=job / "station-01" / "truth" / "rig.yaml",
        prior_dir=surveyed.out_dir / "priors",
        workers=1,
    )
    assert r.failed == ("station-02",)
    doc = json.loads((out / "job.json").read_text())
    assert doc["surveyed"] == ["station-01"] and doc["failed"] == ["station-02"]
    (bad,) = [s for s in doc["stations"] if s["status"] == "failed"]
    assert bad["error"].startswith("InputDataError") and bad["survey"] is None
    assert not (out / "stations" / "station-02").exists() and (out / "dem.tif").is_file()
    assert len(json.loads((out / "merge.json").read_text())["stations"]) == 1
    # Every station failing writes nothing.
    for f in (broken / "station-01" / "survey" / "left").iterdir():
        f.unlink()
    with pytest.raises(InputDataError, match="every station"):
        survey_job(broken, tmp_path / "none", rig=job / "station-01" / "truth" / "rig.yaml", workers=1)
    assert not (tmp_path / "none").exists()


def test_load_job_errors(job, tmp_path):
    with pytest.raises(InputDataError, match="does not exist"):
        load_job(tmp_path / "nowhere")
    with pytest.raises(SchemaError, match="not 'job'"):
        load_job(job / "station-01")
    j = tmp_path / "j"
    j.mkdir()
    base = {"schema_version": 1, "kind": "job", "crs": CRS}
    for stations, match in (([], "non-empty"), (["../x"], "folder names"), (["a", "a"], "twice")):
        (j / "site.yaml").write_text(yaml.safe_dump({**base, "stations": stations}))
        with pytest.raises(SchemaError, match=match):
            load_job(j)
    (j / "site.yaml").write_text(yaml.safe_dump({**base, "stations": ["station-01"]}))
    with pytest.raises(InputDataError, match="station station-01 has no site folder"):
        load_job(j)


def test_simulate_job_errors(tmp_path):
    from inspect_cli.simulate.config import config_for, georef_for
    from inspect_cli.simulate.stations import simulate_job

    cfg = config_for("smooth-slope", "tiny", 0)
    with pytest.raises(ParameterError, match="GeorefConfig.crs"):
        simulate_job(tmp_path / "a", cfg, 2, None)
    with pytest.raises(ParameterError, match="whole number"):
        simulate_job(tmp_path / "a", cfg, 2, georef_for(CRS, ORIGIN), step_m=8.01)
    with pytest.raises(ParameterError, match="1 to 99"):
        simulate_job(tmp_path / "a", cfg, 0, georef_for(CRS, ORIGIN))
    assert not (tmp_path / "a").exists()


def test_cli(job, surveyed, tmp_path, tiny_site):
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    runner = CliRunner()
    rig = str(job / "station-01" / "truth" / "rig.yaml")
    priors = str(surveyed.out_dir / "priors")
    ok = runner.invoke(
        app, ["survey", str(job), "--rig", rig, "--prior-dir", priors, "-o", str(tmp_path / "o"), "--json"]
    )
    assert ok.exit_code == 0, ok.output
    assert json.loads(ok.stdout.strip().splitlines()[-1])["surveyed"] == ["station-01", "station-02"]
    again = runner.invoke(
        app, ["survey", str(job), "--rig", rig, "--prior-dir", priors, "-o", str(tmp_path / "o")]
    )
    assert again.exit_code == 1 and "--force" in again.output
    bad = runner.invoke(app, ["survey", str(job), "--prior", priors, "-o", str(tmp_path / "p")])
    assert bad.exit_code == 1 and "--prior-dir" in bad.output and "Traceback" not in bad.output
    missing = runner.invoke(
        app, ["survey", str(job), "--prior-dir", str(tmp_path), "-o", str(tmp_path / "p")]
    )
    assert missing.exit_code == 1 and "station-01.tif" in missing.output
    method = runner.invoke(app, ["survey", str(job), "--method", "nope", "-o", str(tmp_path / "p")])
    assert method.exit_code == 1 and "--method" in method.output and "every station" not in method.output
    site = runner.invoke(app, ["survey", str(tiny_site), "-o", str(tmp_path / "p")])
    assert site.exit_code == 1 and "--prior" in site.output
    sim = runner.invoke(app, ["simulate", str(tmp_path / "s"), "--stations", "2"])
    assert sim.exit_code == 1 and "--crs and --site-origin" in sim.output
    step = runner.invoke(
        app, ["simulate", str(tmp_path / "s"), "--stations", "0", "--crs", CRS, "--site-origin", "1,2,3,4"]
    )
    assert step.exit_code == 1 and "--stations must be 1 to 99" in step.output
    assert not (tmp_path / "p").exists() and not (tmp_path / "s").exists()
