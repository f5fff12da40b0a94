"""Calibration on a tiny simulated capture: the capture layout, the CLI commands, `calibrate all`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from inspect_cli.calibrate import l2c
from inspect_cli.calibrate.board import load_board
from inspect_cli.cli.main import app
from inspect_cli.geometry import invert, pose_error, transform_points
from inspect_cli.io.pcd import read_pcd
from inspect_cli.io.tables import read_table
from inspect_cli.kinematics import T_vehicle_sensor
from inspect_cli.rig import load_rig, save_rig
from inspect_cli.simulate import rigs
from inspect_cli.simulate.captures import (
    CALIBRATION_BOOM_DEG,
    SIM_BOARDS,
    STRUCTURE_CLEARANCE_M,
    boom_joints,
    structure_distance_m,
    write_calibration_captures,
)
from inspect_cli.simulate.config import config_for, sensor_rig
from inspect_cli.site import write_site_yaml

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("calsite")
    cfg = config_for("flat", "tiny", 0)
    rng = np.random.default_rng(7)
    truth = sensor_rig(rigs.true_rig(rng), cfg)
    save_rig(truth, root / "truth" / "rig.yaml")
    save_rig(sensor_rig(rigs.nominal_rig(), cfg), root / "rig.yaml")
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


def _pose_T(row: dict, k: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = [row[f"board_q{c}"][k] for c in "xyzw"]
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = [row[f"board_t{c}_m"][k] for c in "xyz"]
    return T


def test_capture_structures_seen_and_clear_of_boards(site):
    """Both LiDARs see the site's wall and boxes in the lidar_camera and boom_sweep scans; no board is near them."""
    truth = load_rig(site / "truth" / "rig.yaml")
    board = SIM_BOARDS["tiny"]
    t = read_table(site / "truth" / "calibration_boards.csv", ("pose",)).columns
    u, v = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5))
    ol = board.outline_m()
    face = ol[0] + u.reshape(-1, 1) * (ol[1] - ol[0]) + v.reshape(-1, 1) * (ol[3] - ol[0])
    d_min = min(
        structure_distance_m(transform_points(_pose_T(t, k), face)).min() for k in range(len(t["pose"]))
    )
    assert d_min >= STRUCTURE_CLEARANCE_M
    jc = boom_joints(CALIBRATION_BOOM_DEG)
    cap = site / "calibration"
    for s in ("lidar_boom", "lidar_cabin"):
        for f in (
            next((cap / "lidar_camera" / "lidar").glob(f"{s}_*.pcd")),
            cap / "boom_sweep" / "lidar" / f"{s}_000003.pcd",
        ):
            d = read_pcd(f)
            P = np.stack([d["x"], d["y"], d["z"]], axis=1)
            T = T_vehicle_sensor(truth, jc, s)[0]
            if "boom_sweep" in str(f):  # step 3's true boom angle
                b = read_table(site / "truth" / "calibration_sweep.csv", ("step", "boom_true_deg")).columns
                T = T_vehicle_sensor(truth, boom_joints(float(b["boom_true_deg"][3])), s)[0]
            on = structure_distance_m(transform_points(T, P)) < 0.1
            # Beyond the ground's extent under the boards: points on vertical faces (16-beam tiny scans).
            assert on.sum() > 100, (s, f.name, on.sum())


@pytest.mark.slow
def test_l2l_scene_planes_better_than_board_planes(site):
    """On a capture with vertical structure the scene refines l2l's board-plane result against the truth.

    Tiny preset (12 poses, 16-beam LiDARs): l2c's cabin range offset is cm off (its 1-sigma ~3 cm), and the
    board-plane l2l inherits it (measured 0.28 deg / 5.7 cm); the scene's patches estimate both offsets
    and fix it (0.024 deg / 0.27 cm). Asserted: the refinement is used, not worse than the board planes by
    more than their 2-sigma, and within 4x its own reported 1-sigma (measured 1.6x, 1.1x) -- a bound
    derived from the noise through the solver's covariance, not a fitted number. l2c's board point
    selection must not lock onto a wall: every pose used, each pose's RMS range residual under 2x the
    range noise.
    """
    truth = load_rig(site / "truth" / "rig.yaml")
    rig = load_rig(site / "rig.yaml")
    from dataclasses import replace

    # True intrinsics (c2c is tested elsewhere); the CAD extrinsics as the start.
    rig = replace(rig, cameras=truth.cameras).with_transform(truth.transforms["T_right_left"])
    board = load_board(site / "calibration" / "board.yaml")
    r = l2c.run(site / "calibration" / "lidar_camera", board, rig, config=l2c.L2CConfig(jackknife=False))
    n_poses = len((site / "calibration" / "lidar_camera" / "poses.csv").read_text().splitlines()) - 1
    for p in r.pairs:
        assert len(p.poses_used) == n_poses, p.poses_skipped
        assert max(p.per_pose_rms_m) < 2.0 * truth.lidars[p.lidar].range_sigma_m, p.per_pose_rms_m
    ll = r.lidar_to_lidar["T_lidar_cabin_lidar_boom"]
    jc = boom_joints(CALIBRATION_BOOM_DEG)
    T_t = invert(T_vehicle_sensor(truth, jc, "lidar_cabin")[0]) @ T_vehicle_sensor(truth, jc, "lidar_boom")[0]
    assert ll["method"] == "scene_planes", ll["warnings"]
    eb = pose_error(np.array(ll["board_planes"]["matrix"]), T_t)
    es = pose_error(np.array(ll["scene_planes"]["matrix"]), T_t)
    sb = {k: np.linalg.norm(v) for k, v in ll["board_planes"]["sigma"].items()}
    ss = {k: np.linalg.norm(v) for k, v in ll["scene_planes"]["sigma"].items()}
    assert es[0] <= eb[0] + 2 * sb["rotation_deg"] and es[1] <= eb[1] + 2 * sb["translation_m"], (es, eb)
    assert es[0] < 4 * ss["rotation_deg"] and es[1] < 4 * ss["translation_m"], (es, ss)
    assert np.array_equal(ll["matrix"], ll["scene_planes"]["matrix"])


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
    d["schema_version"] = 3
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
    # another seed).
    assert vs["T_right_left"]["rotation_deg"] < 0.2
    # 12 poses of a 16-beam cabin LiDAR 4-5 m away cannot pin its range offset (~5 cm 1-sigma): l2c says so.
    cab = next(t for t in d["l2c"]["transforms"] if t["lidar"] == "lidar_cabin")
    assert cab["range_offset_sigma_m"] > 0.01
    assert any("lidar_cabin: range offset" in w and "poorly determined" in w for w in d["l2c"]["warnings"])
    # With the site's wall, container and box even the 16-beam sweep pins both range offsets (l2c's cabin
    # offset is cm off here); before them (ground and small boxes only) the sweep's offsets were too poor
    # to apply. Measured 2.13 / -1.64 cm against 2.0 / -1.5, 1-sigma 0.13 / 0.34 cm.
    ro = d["l2l"]["range_offsets"]
    assert ro is not None and ro["applied"]
    for k, n in enumerate(("lidar_boom", "lidar_cabin")):
        err = abs(
            rig.lidars[n].range_offset_m - load_rig(site / "truth" / "rig.yaml").lidars[n].range_offset_m
        )
        assert err < 3 * ro["sigma_m"][k] + 0.001, (n, err, ro["sigma_m"])
    # Every sweep step takes the scene's planes (1-sigma 0.044-0.058 deg / 0.72-0.86 cm at 16 beams; their
    # errors 0.02-0.08 deg / 0.4-1.1 cm, ICP's 0.1-1.4 deg / 1.5-4.4 cm): docs/calibration.md, l2l.
    assert all(s["init"].endswith("+scene-planes") for s in d["l2l"]["steps"])
    # The boom axis, gauge-free (in the cabin LiDAR frame), and r_l within 3x their reported 1-sigma
    # (measured 0.024 deg, 1-sigma 0.115; r_l 0.08 cm off, 1-sigma 0.79 cm; with ICP at every step, as
    # before the switch's bounds took the 16-beam steps, 1.20 deg and 3.6 cm).
    truth = load_rig(site / "truth" / "rig.yaml")
    a_true = truth.T("T_cabin_lidar_cabin")[:3, :3].T @ np.array(truth.boom_joint.axis_direction_cabin)
    a_est = rig.T("T_cabin_lidar_cabin")[:3, :3].T @ np.array(rig.boom_joint.axis_direction_cabin)
    e_axis_deg = np.degrees(np.arccos(np.clip(abs(a_est @ a_true), -1.0, 1.0)))
    assert e_axis_deg < 3 * d["s2v"]["boom_joint"]["axis_sigma_deg"], e_axis_deg
    # The boom frame's origin is on the axis, its axes the cabin's at reading 0 (as the benchmark's r_l).
    a_c = np.array(truth.boom_joint.axis_direction_cabin)
    v = truth.T("T_boom_lidar_boom")[:3, 3]
    r_true = np.linalg.norm(v - (v @ a_c) * a_c)
    assert abs(d["s2v"]["r_l_m"] - r_true) < 3 * d["s2v"]["r_l_sigma_m"], (d["s2v"]["r_l_m"], r_true)
    # Not asserted: the axis in the cabin frame. It also carries the gauge (the cabin's yaw is CAD's,
    # docs/calibration.md s2v), so its error is the CAD value's (measured 0.275 deg here, the nominal's
    # 0.28 deg) and no bound on it can tell a calibration from the CAD rig; the gauge-free axis above can.
    assert (site / "calibration" / "calibration_report" / "s2v.json").is_file()
    assert (site / "calibration" / "calibration_report" / "l2c_residuals.png").is_file()


def test_cli_all_not_a_site(tmp_path):
    r = CliRunner().invoke(app, ["calibrate", "all", str(tmp_path)])
    assert r.exit_code == 1 and "site.yaml" in r.output
