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
from typing import NamedTuple

import numpy as np
import pytest
import yaml

from inspect_cli.errors import InputDataError, ParameterError, SchemaError
from inspect_cli.io.dem import read_dem
from inspect_cli.job import is_job, load_job

CRS = "EPSG:3006"
ORIGIN = (674_000.0, 6_580_000.0, 100.0, 30.0)
STEP_M = 8.0

PLAIN_TINY_DIGEST = "8e857bcd0ac5620fae95e84ad7ab3604e856b6ab43b0a3fef3a445a669d23c46"
"""Every file of `inspect simulate` tiny seed 0 (smooth-slope, calibration), by the code before stations;
since rig.yaml v2 (issue 17) rig.yaml, truth/rig.yaml (version 2, the same rig), frames.csv's header
(image_<camera>) and site.yaml's rig_kind changed, every other file is as before."""
GEOREF_TINY_DIGEST = "7a546551f87faefc4edae4285f9703c560a02fcbaedc97dcd76f8e559708af9c"
"""The same with --crs EPSG:3006 --site-origin 674000,6580000,100,30."""


ADDED_SINCE = {"truth/control.csv", "calibration/antenna_tape.yaml", "truth/drive.yaml"}
"""Files the simulator writes since the digests were taken (issue 19's control points, and a georeferenced
site's placement captures, each drawn from their own seed stream): left out, so that the digests still show
every other file byte-identical."""
ADDED_DIRS = ("calibration/drive/",)
"""Folders the simulator writes since (issue 19's straight drive of a georeferenced site), left out alike."""


def digest(root: Path) -> str:
    h = hashlib.sha256()
    for d, _, files in sorted(os.walk(root)):
        for f in sorted(files):
            p = os.path.join(d, f)
            rel = os.path.relpath(p, root)
            if rel in ADDED_SINCE or rel.startswith(ADDED_DIRS):
                continue
            h.update(rel.encode())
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


class Surveyed(NamedTuple):
    """The job surveyed once by `inspect survey JOB` (its priors made from the stations' scans)."""

    out_dir: Path
    """OUT: stations/, priors/, dem.tif, merge.json, job.json."""
    args: list[str]
    """The command line it ran (the CLI test runs it again, without --force)."""
    printed: dict
    """What it printed with --json."""


@pytest.fixture(scope="module")
def surveyed(job, tmp_path_factory) -> Surveyed:
    """`inspect survey JOB --rig station-01's true rig --jobs 2 --json`: the CLI's run is the library's
    survey_job with the CLI's defaults (SurveyConfig's), so the tests of the merge read this one run."""
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    out = tmp_path_factory.mktemp("job-survey") / "out"
    args = ["survey", str(job), "--rig", str(job / "station-01" / "truth" / "rig.yaml"), "-o", str(out)]
    r = CliRunner().invoke(app, [*args, "--jobs", "2", "--json"])
    assert r.exit_code == 0, r.output
    return Surveyed(out, args, json.loads(r.stdout.strip().splitlines()[-1]))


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


def _job_with_a_broken_station(job, tmp_path):
    """A copy of ``job`` whose station-02 has lost its left images (its survey fails)."""
    broken = tmp_path / "job"
    shutil.copytree(job, broken)
    for f in (broken / "station-02" / "survey" / "left").iterdir():
        f.unlink()
    return broken


def test_failed_station_is_reported_and_the_rest_merged(job, surveyed, tmp_path):
    from inspect_cli.survey.job import survey_job

    broken = _job_with_a_broken_station(job, tmp_path)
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
    priors = str(surveyed.out_dir / "priors")
    # The module's survey of the job is the CLI's (the fixture): what it printed, then the same again.
    assert surveyed.printed["surveyed"] == ["station-01", "station-02"]
    assert surveyed.printed["output"] == str(surveyed.out_dir)
    before = sorted(p.relative_to(surveyed.out_dir) for p in surveyed.out_dir.rglob("*"))
    again = runner.invoke(app, [*surveyed.args, "--prior-dir", priors])
    assert again.exit_code == 1 and "--force" in again.output
    assert sorted(p.relative_to(surveyed.out_dir) for p in surveyed.out_dir.rglob("*")) == before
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


def test_boundary_segments_outline_a_mask():
    from inspect_cli.io.dem import Grid
    from inspect_cli.report.stations import boundary_segments

    g = Grid(10.0, 20.0, 0.5, 4, 3)  # 2 m by 1.5 m, row 0 the northern one (y 21.0 .. 21.5)
    mask = np.zeros(g.shape, bool)
    mask[0, 1:3] = True  # two cells: x 10.5 .. 11.5, y 21.0 .. 21.5
    seg = boundary_segments(mask, g)
    # A 1 x 0.5 m rectangle: 6 cell edges, perimeter 3 m, every end on its corners' lines.
    assert len(seg) == 6
    assert np.isclose(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1).sum(), 3.0)
    np.testing.assert_allclose([seg[..., 0].min(), seg[..., 0].max()], [10.5, 11.5])
    np.testing.assert_allclose([seg[..., 1].min(), seg[..., 1].max()], [21.0, 21.5])


def test_report_of_a_merged_survey_states_the_stations(job, surveyed, tmp_path):
    from inspect_cli.report.run import run as report_run
    from inspect_cli.report.stations import read_merge, station_outlines
    from inspect_cli.report.terminal import verdict_lines

    out = surveyed.out_dir
    merge = json.loads((out / "merge.json").read_text())
    rep = report_run(out, load_job(job).design_path, tmp_path / "report")
    st = rep.summary["stations"]
    assert st["crs"] == CRS and st["count"] == 2 and st["merge_json"] == str(out / "merge.json")
    for got, want in zip(st["stations"], merge["stations"], strict=True):
        assert got["correction"] == want["correction"]
        assert got["correction_sigma"] == want["correction_sigma"]
        assert got["residual_after"]["std_cm"] == want["residual_after"]["std_cm"]
        assert got["outline"] == "station dem.tif"
    html = (rep.out_dir / "report.html").read_text()
    assert 'id="stations"' in html and CRS in html and "station-02" in html and "±" in html
    assert any("2 stations merged in EPSG:3006" in line for line in verdict_lines(rep))
    # Each footprint is its station's own DEM's, moved by its correction: a closed outline around
    # the station's valid cells (its bounding box, to the outline raster's 0.25 m and the cm correction).
    outlines = station_outlines(read_merge(out / "dem.tif"), read_dem(out / "dem.tif"), out)
    for o, name in zip(outlines, ("station-01", "station-02"), strict=True):
        d = read_dem(out / "stations" / name / "dem.tif")
        X, Y = d.grid.centers()
        ok = np.isfinite(d.elevation)
        xy = o.segments.reshape(-1, 2)
        assert o.label == name
        assert abs(xy[:, 0].min() - X[ok].min()) < 0.35 and abs(xy[:, 1].max() - Y[ok].max()) < 0.35
    # Without the station folders: the merged DEM's station band outlines them, and the report says so.
    alone = tmp_path / "alone"
    alone.mkdir()
    for f in ("dem.tif", "merge.json"):
        shutil.copy(out / f, alone / f)
    doc = json.loads((alone / "merge.json").read_text())
    for s in doc["stations"]:
        s["survey"] = str(tmp_path / "moved" / Path(s["survey"]).name)
    (alone / "merge.json").write_text(json.dumps(doc))
    outlines = station_outlines(read_merge(alone / "dem.tif"), read_dem(alone / "dem.tif"), alone)
    assert [o.source for o in outlines] == ["merged station band"] * 2
    # A single survey has no stations section.
    one = report_run(out / "stations" / "station-01", load_job(job).design_path, tmp_path / "one")
    assert one.summary["stations"] is None
    assert 'id="stations"' not in (one.out_dir / "report.html").read_text()


@pytest.fixture(scope="module")
def cluster():
    """One in-process Dask worker (cheap; the survey runs in its thread, as on a worker that cannot fork)."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as c:
        yield c


def test_survey_job_on_a_dask_cluster(job, surveyed, cluster, tmp_path):
    from inspect_cli.survey.config import SurveyConfig
    from inspect_cli.survey.job import survey_job

    broken = _job_with_a_broken_station(job, tmp_path)
    out = tmp_path / "out"
    r = survey_job(
        broken,
        out,
        rig=job / "station-01" / "truth" / "rig.yaml",
        config=SurveyConfig(threads=1),
        prior_dir=surveyed.out_dir / "priors",
        scheduler=cluster.scheduler_address,
    )
    # The failed station is named and the rest merged, as with the local pool.
    assert r.failed == ("station-02",)
    doc = json.loads((out / "job.json").read_text())
    assert doc["scheduler"] == cluster.scheduler_address and doc["workers"] == 1
    assert doc["failed"] == ["station-02"] and doc["stations"][1]["error"].startswith("InputDataError")
    # On a worker the keyframe runs are not forked.
    assert doc["survey_config"]["processes"] is False
    # One thread per station, as the local pool of two gave each: the same survey, to the byte.
    for f in ("dem.tif", "poses.csv"):
        a = (out / "stations" / "station-01" / f).read_bytes()
        assert a == (surveyed.out_dir / "stations" / "station-01" / f).read_bytes(), f
    assert (out / "dem.tif").is_file()


def test_a_task_the_cluster_loses_is_reported_not_raised(cluster):
    distributed = pytest.importorskip("distributed")
    from inspect_cli.survey.cluster import map_on_cluster

    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        got = map_on_cluster(
            client, _reciprocal, [1, 0, 4], lambda item, err: f"{item}: {type(err).__name__}"
        )
    assert got == [1.0, "0: ZeroDivisionError", 0.25]


def _reciprocal(x: int) -> float:
    return 1 / x


def test_an_unreachable_scheduler_is_one_message_and_nothing_written(job, surveyed, tmp_path):
    pytest.importorskip("distributed")
    import socket

    from typer.testing import CliRunner

    from inspect_cli.cli.main import app
    from inspect_cli.survey.job import survey_job

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    rig = job / "station-01" / "truth" / "rig.yaml"
    with pytest.raises(ParameterError, match="cannot reach the Dask scheduler") as err:
        survey_job(job, tmp_path / "o", rig=rig, scheduler=address, scheduler_timeout_s=2.0)
    assert err.value.parameter == "scheduler"
    res = CliRunner().invoke(
        app,
        ["survey", str(job), "--rig", str(rig), "--prior-dir", str(surveyed.out_dir / "priors"),
         "--scheduler", address, "-o", str(tmp_path / "o")],
    )  # fmt: skip
    assert res.exit_code == 1 and f"--scheduler {address}" in res.output
    assert "Traceback" not in res.output
    bad = CliRunner().invoke(app, ["survey", str(job), "--scheduler", "foo://x", "-o", str(tmp_path / "o")])
    assert bad.exit_code == 1 and "unknown address scheme" in bad.output
    assert not (tmp_path / "o").exists() and not list(tmp_path.glob(".o*"))


def test_an_open_port_that_is_not_a_scheduler_is_one_clear_error(job, tmp_path):
    """A plain listener accepts the connection and never speaks Dask: distributed's own connect would wait
    for its handshake for ever; the probe gives up and says so, without Dask's noise on stderr."""
    pytest.importorskip("distributed")
    import socket
    import subprocess
    import sys

    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        address = f"tcp://127.0.0.1:{listener.getsockname()[1]}"
        r = subprocess.run(
            [sys.executable, "-m", "inspect_cli.cli.main", "survey", str(job), "--rig",
             str(job / "station-01" / "truth" / "rig.yaml"), "--scheduler", address, "-o", str(tmp_path / "o")],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"error: --scheduler {address}:")
    assert "no Dask scheduler" in lines[0] and "handshake" in lines[0]
    assert not (tmp_path / "o").exists() and not list(tmp_path.glob(".o*"))


def test_a_scheduler_without_dask_installed_says_what_to_install(monkeypatch):
    import sys

    from inspect_cli.survey.cluster import scheduler_client

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(ParameterError, match=r"inspect-cli\[cluster\]") as err:
        with scheduler_client("tcp://127.0.0.1:8786"):
            pass
    assert err.value.parameter == "scheduler"


def test_the_handshake_probe_works_inside_a_running_event_loop():
    """Called from async code (a notebook's loop), the probe still tells a silent port from a scheduler
    instead of failing on asyncio.run's "cannot be called from a running event loop"."""
    pytest.importorskip("distributed")
    import asyncio
    import socket

    from inspect_cli.survey.cluster import NotAScheduler, _probe

    async def inside() -> str:
        with socket.socket() as listener:
            listener.bind(("127.0.0.1", 0))
            listener.listen()
            with pytest.raises(NotAScheduler) as err:
                _probe(f"tcp://127.0.0.1:{listener.getsockname()[1]}", 1.0)
        return str(err.value)

    assert "sent no Dask handshake" in asyncio.run(inside())  # not "answered ... (RuntimeError)"
