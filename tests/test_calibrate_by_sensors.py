"""`calibrate all` runs the steps the rig's sensors allow (calibrate/plan.py), says which it skipped and why,
and which parts of the rig stay at CAD quality; it fails with one message only when nothing can be calibrated."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from inspect_cli.calibrate.plan import plan_for
from inspect_cli.cli.main import app
from inspect_cli.errors import ParameterError, RigError
from inspect_cli.geometry import pose_error
from inspect_cli.rig import load_rig, rig_to_dict, save_rig
from inspect_cli.simulate import rigs
from inspect_cli.simulate.captures import write_calibration_captures
from inspect_cli.simulate.config import config_for, sensor_rig
from inspect_cli.site import write_site_yaml

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "tiny-site"


def _kind(kind: str):
    return rigs.rig_of_kind(rigs.nominal_rig(), kind)


def test_plan_follows_the_sensors():
    assert plan_for(_kind("standard")).steps == ("c2c", "l2c", "l2l", "s2v")
    one = plan_for(_kind("one-lidar"))
    assert one.steps == ("c2c", "l2c") and one.sweep is None
    assert [s.step for s in one.skipped] == ["l2l", "s2v"]
    assert all("needs two LiDARs" in s.why for s in one.skipped)
    stereo = plan_for(_kind("stereo-only"))
    assert stereo.steps == ("c2c",) and stereo.stereo == ("left", "right")
    assert "l2c needs at least one camera and at least one LiDAR" in stereo.skipped[0].why
    # Two LiDARs both on the cabin: no boom sweep to register, said by link.
    renamed = rigs.nominal_rig().renamed({"lidar_boom": "mast_lidar"})
    p = plan_for(replace(renamed, links={**renamed.links, "mast_lidar": "cabin"}))
    assert p.steps == ("c2c", "l2c")
    assert "needs a LiDAR on the boom and one on the cabin" in p.skipped[0].why


def test_nothing_to_calibrate_is_one_message(tmp_path):
    """One camera, no LiDAR: no step can run; the CLI says so before any work and writes nothing."""
    site = tmp_path / "site"
    shutil.copytree(SAMPLE / "calibration", site / "calibration")
    shutil.copy(SAMPLE / "site.yaml", site / "site.yaml")
    d = rig_to_dict(load_rig(SAMPLE / "rig.yaml"))
    d["cameras"].pop("right")
    d.pop("stereo")
    d["lidars"] = {}
    d["transforms"] = {n: t for n, t in d["transforms"].items() if n == "T_boom_left"}
    (site / "rig.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(RigError, match="has no sensors any step can calibrate"):
        plan_for(load_rig(site / "rig.yaml"))
    r = CliRunner().invoke(app, ["calibrate", "all", str(site)])
    assert r.exit_code == 1 and "has no sensors any step can calibrate" in r.output, r.output
    assert "c2c needs two cameras" in r.output and "Traceback" not in r.output
    assert not (site / "calibration" / "rig.yaml").exists()
    assert not (site / "calibration" / "calibration_report").exists()


@pytest.fixture(scope="module")
def one_lidar_site(tmp_path_factory) -> Path:
    """The tiny one-LiDAR machine's calibration captures (no survey: `calibrate all` reads only these)."""
    root = tmp_path_factory.mktemp("one-lidar") / "site"
    cfg = config_for("flat", "tiny", 0, rig_kind="one-lidar")
    rng = np.random.default_rng(11)
    truth = sensor_rig(rigs.rig_of_kind(rigs.true_rig(rng), "one-lidar"), cfg)
    save_rig(truth, root / "truth" / "rig.yaml")
    save_rig(sensor_rig(rigs.rig_of_kind(rigs.nominal_rig(), "one-lidar"), cfg), root / "rig.yaml")
    write_site_yaml(root, {"schema_version": 1, "name": "one-lidar"})
    write_calibration_captures(root, truth, "tiny", rng)
    return root


def test_one_lidar_captures_hold_its_sensors_only(one_lidar_site):
    cal = one_lidar_site / "calibration"
    assert not (cal / "boom_sweep").exists()
    head = (cal / "lidar_camera" / "poses.csv").read_text().splitlines()[0].split(",")
    assert [h for h in head if h.startswith(("image_", "scan_"))] == [
        "image_left",
        "image_right",
        "scan_lidar_boom",
    ]


@pytest.mark.slow
def test_one_lidar_calibrates_c2c_and_l2c(one_lidar_site, tmp_path):
    r = CliRunner().invoke(
        app,
        ["calibrate", "all", str(one_lidar_site), "-o", str(tmp_path / "rig.yaml"), "--json"],
        terminal_width=200,
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert {o["step"] for o in out["overview"]} == {"c2c", "l2c"}
    assert out["l2l"] is None and out["s2v"] is None
    assert [s["step"] for s in out["plan"]["skipped"]] == ["l2l", "s2v"]
    assert "skipped l2l: l2l needs two LiDARs" in r.output
    assert out["plan"]["cad_quality"] == ["T_boom_left", "T_boom_lidar_boom", "boom_joint"]
    rep = tmp_path / "calibration_report"
    assert json.loads((rep / "plan.json").read_text()) == out["plan"]
    assert not (rep / "l2l.json").exists() and not (rep / "s2v.json").exists()
    rig, truth = load_rig(tmp_path / "rig.yaml"), load_rig(one_lidar_site / "truth" / "rig.yaml")
    assert "skipped l2l, s2v" in rig.notes and "T_boom_lidar_boom" in rig.notes
    # The LiDAR is placed from the camera through l2c, so the two agree whatever the CAD error.
    T = rig.T("T_boom_left") @ rig.T("T_left_lidar_boom")
    assert np.allclose(rig.T("T_boom_lidar_boom"), T)
    # l2c's camera-LiDAR transform is the true one within 3 sigma of its stated covariance per axis; the
    # CAD start was 1 deg / 3 cm off per mount (simulate/rigs.py).
    tr = rig.transforms["T_left_lidar_boom"]
    rot_deg, t_m = pose_error(truth.T_frames("left", "lidar_boom"), tr.matrix)
    s = np.sqrt(np.diag(np.asarray(tr.covariance)))
    assert rot_deg < 3 * np.degrees(np.linalg.norm(s[:3])) and t_m < 3 * np.linalg.norm(s[3:])


NAMES = (("left", "cam_a"), ("right", "cam_b"), ("lidar_boom", "mast_lidar"), ("lidar_cabin", "roof_lidar"))


@pytest.fixture(scope="module")
def renamed_site(tmp_path_factory) -> Path:
    """The tiny site (smooth-slope, seed 0) of a machine whose sensors have other names (NAMES), calibrated."""
    from inspect_cli.simulate.run import simulate

    root = tmp_path_factory.mktemp("renamed") / "site"
    simulate(root, config_for("smooth-slope", "tiny", 0, sensor_names=NAMES))
    return root


@pytest.mark.slow
def test_renamed_sensors_simulate_calibrate_prior_survey(renamed_site, tmp_path):
    """Every file follows the rig's names, and simulate -> calibrate all -> prior -> survey goes through."""
    from inspect_cli.calibrate.api import run_all
    from inspect_cli.io.tables import read_frames
    from inspect_cli.prior.run import run as prior_run
    from inspect_cli.survey.config import SurveyConfig
    from inspect_cli.survey.run import run as survey_run

    site, cal = renamed_site, renamed_site / "calibration"
    nominal = load_rig(site / "rig.yaml")
    assert nominal.stereo_pair == ("cam_a", "cam_b") and list(nominal.lidars) == ["mast_lidar", "roof_lidar"]
    assert sorted(p.name for p in (cal / "stereo").iterdir() if p.is_dir()) == ["cam_a", "cam_b"]
    head = (cal / "lidar_camera" / "poses.csv").read_text().splitlines()[0]
    assert head.endswith("image_cam_a,image_cam_b,scan_mast_lidar,scan_roof_lidar")
    assert (
        (cal / "boom_sweep" / "sweep.csv")
        .read_text()
        .splitlines()[0]
        .endswith("scan_mast_lidar,scan_roof_lidar")
    )
    assert read_frames(site / "survey" / "frames.csv", ("cam_a", "cam_b"))["image_cam_a"][0].startswith(
        "cam_a/"
    )
    r = run_all(site, tmp_path / "rig.yaml")
    assert r.plan["steps"] == ["c2c", "l2c", "l2l", "s2v"] and r.plan["sweep_lidars"] == [
        "mast_lidar",
        "roof_lidar",
    ]
    rig = load_rig(tmp_path / "rig.yaml")
    assert {
        rig.transforms[n].source for n in ("T_boom_cam_a", "T_boom_mast_lidar", "T_cabin_roof_lidar")
    } == {"s2v"}
    assert rig.transforms["T_cam_b_cam_a"].source == "c2c" and rig.boom_joint.source == "s2v"
    # The nominal stereo rotation is exactly 0.30 deg off (simulate/rigs.py): the bound demands c2c's work.
    vs = {t["name"]: t for t in r.vs_truth["transforms"]}
    assert vs["T_cam_b_cam_a"]["rotation_deg"] < 0.2
    assert {o["name"] for o in r.overview()} >= {"T_cam_b_cam_a", "T_roof_lidar_mast_lidar", "T_boom_cam_a"}
    p = prior_run(site, rig, out_path=tmp_path / "prior.tif")
    assert p.points_used > 0
    s = survey_run(
        site,
        tmp_path / "rig.yaml",
        tmp_path / "prior.tif",
        tmp_path / "s",
        SurveyConfig(method="single-view"),
    )
    assert s.summary["points"] > 0


@pytest.mark.slow
def test_renamed_sensors_through_a_recording(renamed_site, tmp_path):
    """export-bag names the topics after the rig's cameras and LiDARs; ingest writes survey/<camera>/,
    frames.csv's image_<camera> and scans.csv's LiDAR names from the rig (no left/right assumed)."""
    import csv

    from inspect_cli.ingest.config import config_from
    from inspect_cli.ingest.export import export_bag
    from inspect_cli.ingest.run import run as ingest_run

    e = export_bag(renamed_site, tmp_path / "bag", "mcap")
    assert e.ingest_config["images"] == {
        "cam_a": "/camera/cam_a/image_raw/compressed",
        "cam_b": "/camera/cam_b/image_raw/compressed",
    }
    assert set(e.ingest_config["lidars"]) == {"mast_lidar", "roof_lidar"}
    ingest_run([tmp_path / "bag"], tmp_path / "site", renamed_site / "rig.yaml", config_from(e.ingest_config))
    survey = tmp_path / "site" / "survey"
    head = (survey / "frames.csv").read_text().splitlines()[0]
    assert (
        head.endswith("image_cam_a,image_cam_b")
        and (survey / "cam_a").is_dir()
        and (survey / "cam_b").is_dir()
    )
    assert not (survey / "left").exists()
    with open(survey / "lidar" / "scans.csv", newline="") as f:
        assert {row["sensor"] for row in csv.DictReader(f)} == {"mast_lidar", "roof_lidar"}
    # The rig's pair decides: images mapped to other names are refused, naming the pair.
    bad = {**e.ingest_config, "images": {"left": "/a", "right": "/b"}}
    with pytest.raises(ParameterError, match="stereo pair cam_a and cam_b"):
        ingest_run([tmp_path / "bag"], tmp_path / "site2", renamed_site / "rig.yaml", config_from(bad))


def test_stereo_only_reads_only_the_stereo_capture(tmp_path, monkeypatch):
    """A stereo-only rig's `calibrate all` checks and reads calibration/stereo alone (no lidar_camera/, boom_sweep/)."""
    site = tmp_path / "site"
    (site / "calibration").mkdir(parents=True)
    shutil.copytree(SAMPLE / "calibration" / "stereo", site / "calibration" / "stereo")
    shutil.copy(SAMPLE / "calibration" / "board.yaml", site / "calibration" / "board.yaml")
    shutil.copy(SAMPLE / "site.yaml", site / "site.yaml")
    save_rig(_kind("stereo-only"), site / "rig.yaml")

    class Reached(Exception):
        pass

    def c2c_run(capture_dir, board, rig=None, **kw):
        assert Path(capture_dir) == site / "calibration" / "stereo" and rig.stereo_pair == ("left", "right")
        raise Reached

    monkeypatch.setattr("inspect_cli.calibrate.c2c.run", c2c_run)
    from inspect_cli.calibrate.api import run_all

    with pytest.raises(Reached):
        run_all(site)
    assert not (site / "calibration" / "rig.yaml").exists()
