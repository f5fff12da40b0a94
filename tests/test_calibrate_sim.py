"""Calibration on a tiny simulated capture: the capture layout, the CLI commands, `calibrate all`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from inspect_cli.calibrate.board import load_board
from inspect_cli.cli.main import app
from inspect_cli.rig import load_rig, save_rig
from inspect_cli.simulate import rigs
from inspect_cli.simulate.captures import SIM_BOARDS, write_calibration_captures
from inspect_cli.simulate.run import _sensor_rig, config_for
from inspect_cli.site import write_site_yaml

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("calsite")
    cfg = config_for("flat", "tiny", 0)
    rng = np.random.default_rng(7)
    truth = _sensor_rig(rigs.true_rig(rng), cfg)
    save_rig(truth, root / "truth" / "rig.yaml")
    save_rig(_sensor_rig(rigs.nominal_rig(), cfg), root / "rig.yaml")
    write_site_yaml(root, {"schema_version": 1, "name": "calsite"})
    write_calibration_captures(root, truth, "tiny", rng)
    return root


def test_board_files_match_simulator():
    for name, b in (
        ("board-9x6-80mm-sim", SIM_BOARDS["standard"]),
        ("board-7x4-120mm-sim", SIM_BOARDS["tiny"]),
    ):
        assert load_board(REPO / "calib" / f"{name}.yaml") == b


def test_capture_layout(site):
    cal = site / "calibration"
    assert load_board(cal / "board.yaml") == SIM_BOARDS["tiny"]
    assert (
        len(list((cal / "stereo" / "left").glob("*.png")))
        == len(list((cal / "stereo" / "right").glob("*.png")))
        >= 12
    )
    head = (cal / "lidar_camera" / "poses.csv").read_text().splitlines()
    assert head[0].split(",")[-4:] == ["image_left", "image_right", "scan_lidar_boom", "scan_lidar_cabin"]
    assert len(head) - 1 >= 10
    sweep = (cal / "boom_sweep" / "sweep.csv").read_text().splitlines()
    boom = [float(r.split(",")[3]) for r in sweep[1:]]
    assert max(boom) - min(boom) >= 30


def test_cli_l2c_missing_scan(site, tmp_path):
    cap = tmp_path / "lc"
    shutil.copytree(site / "calibration" / "lidar_camera", cap)
    next((cap / "lidar").glob("lidar_boom_*.pcd")).unlink()
    r = CliRunner().invoke(
        app,
        [
            "calibrate",
            "l2c",
            str(cap),
            "--rig",
            str(site / "rig.yaml"),
            "--board-file",
            str(site / "calibration" / "board.yaml"),
            "-o",
            str(tmp_path / "r.yaml"),
        ],
    )
    assert r.exit_code == 1
    assert "LiDAR scan missing" in r.output
    assert not (tmp_path / "r.yaml").exists()
    assert CliRunner().invoke(app, ["calibrate", "l2c", "--help"]).exit_code == 0
    assert CliRunner().invoke(app, ["calibrate", "s2v", "--help"]).exit_code == 0
    assert CliRunner().invoke(app, ["calibrate", "l2l", "--help"]).exit_code == 0


def test_cli_rig_other_schema(site, tmp_path):
    d = yaml.safe_load((site / "rig.yaml").read_text())
    d["schema_version"] = 2
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(d))
    r = CliRunner().invoke(
        app,
        ["calibrate", "s2v", str(site / "calibration" / "boom_sweep"), "--rig", str(tmp_path / "rig.yaml")],
    )
    assert r.exit_code == 1 and "schema_version" in r.output


@pytest.mark.slow
def test_cli_all(site):
    r = CliRunner().invoke(app, ["-q", "calibrate", "all", str(site), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    rig = load_rig(site / "calibration" / "rig.yaml")
    assert {
        rig.transforms[n].source for n in ("T_boom_left", "T_boom_lidar_boom", "T_cabin_lidar_cabin")
    } == {"s2v"}
    assert rig.transforms["T_right_left"].source == "c2c"
    assert rig.boom_joint.source == "s2v"
    vs = {t["name"]: t for t in d["vs_truth"]["transforms"]}
    # Tiny preset: 16-beam LiDARs and 320x180 cameras. The nominal rig is exactly 0.30 deg off in the stereo
    # rotation (simulate/rigs.py), so this bound demands a real improvement (measured 0.12 deg here, 0.03 on
    # another seed). The boom axis is NOT better than CAD at this preset (0.57 deg here, 0.78 before the l2c
    # fixes, against the nominal's 0.28: the truth is CAD turned 0.5 deg about a random axis; the standard
    # preset gets 0.08-0.21 deg in the cabin LiDAR frame, docs/benchmarks.md): the tiny sweep's ICP steps
    # (16 beams) limit it to ~0.4 deg even with the true range offsets (docs/calibration.md, known limits),
    # so the bound only catches a broken chain.
    assert vs["T_right_left"]["rotation_deg"] < 0.2
    # 12 poses of a 16-beam cabin LiDAR 4-5 m away cannot pin its range offset (~5 cm 1-sigma): l2c says so.
    cab = next(t for t in d["l2c"]["transforms"] if t["lidar"] == "lidar_cabin")
    assert cab["range_offset_sigma_m"] > 0.01
    assert any("lidar_cabin: range offset" in w and "poorly determined" in w for w in d["l2c"]["warnings"])
    # 16-beam scans hold too few points on the sweep's boxes for the scene's range offsets: l2c's are kept.
    ro = d["l2l"]["range_offsets"]
    assert ro is None or not ro["applied"]
    assert d["vs_truth"]["boom_joint"]["axis_deg"] < 1.5
    assert 2.0 < d["s2v"]["r_l_m"] < 3.0
    assert (site / "calibration" / "calibration_report" / "s2v.json").is_file()
    assert (site / "calibration" / "calibration_report" / "l2c_residuals.png").is_file()


def test_cli_all_not_a_site(tmp_path):
    r = CliRunner().invoke(app, ["calibrate", "all", str(tmp_path)])
    assert r.exit_code == 1 and "site.yaml" in r.output
