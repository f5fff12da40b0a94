"""calibrate diff / export on the simulator's rigs (no data needed)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import yaml
from typer.testing import CliRunner

from inspect_cli.calibrate import diff, export
from inspect_cli.cli.main import app
from inspect_cli.geometry import make_T, rot_axis_angle
from inspect_cli.rig import Transform, load_rig, save_rig
from inspect_cli.simulate.rigs import nominal_rig


def _rigs(tmp_path):
    a = nominal_rig()
    T = a.T("T_boom_left")
    dT = make_T(rot_axis_angle(np.array([0, 0, 1.0]), np.radians(0.5)), [0.01, 0.0, 0.0])
    b = a.with_transform(Transform("T_boom_left", dT @ T, source="l2c"))
    from dataclasses import replace

    cam = a.cameras["left"]
    b = b.with_camera(
        replace(
            cam,
            intrinsics=(
                cam.intrinsics[0] + 2,
                cam.intrinsics[1] + 1,
                cam.intrinsics[2] + 3,
                cam.intrinsics[3] + 4,
            ),
        )
    )
    pa, pb = save_rig(a, tmp_path / "a.yaml"), save_rig(b, tmp_path / "b.yaml")
    return pa, pb


def test_diff_values(tmp_path):
    pa, pb = _rigs(tmp_path)
    d = diff.run(pa, pb)
    t = d.transform("T_boom_left")
    assert abs(t.rotation_deg - 0.5) < 1e-9
    # dT rotates about the boom origin, so the translation also moves by the rotation of t.
    assert t.translation_m > 0.005
    assert d.transform("T_right_left").rotation_deg < 1e-9
    c = d.camera("left")
    assert abs(c.focal_px - 2) < 1e-9 and abs(c.principal_px - 5) < 1e-9


def test_cli_diff_json(tmp_path):
    pa, pb = _rigs(tmp_path)
    r = CliRunner().invoke(app, ["-q", "calibrate", "diff", str(pa), str(pb), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert {t["name"] for t in d["transforms"]} >= {"T_boom_left", "T_right_left"}
    assert {"name", "focal_px", "principal_px"} <= set(d["cameras"][0])


def test_cli_diff_bad_schema(tmp_path):
    pa, _ = _rigs(tmp_path)
    d = yaml.safe_load(pa.read_text())
    d["schema_version"] = 99
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(d))
    r = CliRunner().invoke(app, ["calibrate", "diff", str(pa), str(tmp_path / "bad.yaml")])
    assert r.exit_code == 1
    assert "schema_version" in r.output


def test_export_formats(tmp_path):
    pa, _ = _rigs(tmp_path)
    rig = load_rig(pa)
    k = export.run(pa, "kalibr")
    cc = yaml.safe_load(k.paths[0].read_text())
    assert np.allclose(cc["cam1"]["T_cn_cnm1"], rig.T("T_right_left"))
    assert cc["cam0"]["intrinsics"] == list(rig.cameras["left"].intrinsics)
    o = export.run(pa, "opencv", tmp_path / "stereo.yaml")
    fs = cv2.FileStorage(str(o.paths[0]), cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("K1").mat(), rig.cameras["left"].K)
    assert np.allclose(fs.getNode("T").mat().ravel(), rig.T("T_right_left")[:3, 3])
    r = export.run(pa, "ros", tmp_path / "ros")
    info = yaml.safe_load(r.paths[1].read_text())
    P = np.array(info["projection_matrix"]["data"]).reshape(3, 4)
    # ROS: P[0,3] = -fx' * baseline for the right camera.
    assert abs(-P[0, 3] / P[0, 0] - rig.baseline_m) < 1e-6


def test_cli_export(tmp_path):
    pa, _ = _rigs(tmp_path)
    r = CliRunner().invoke(
        app,
        ["-q", "calibrate", "export", str(pa), "--to", "kalibr", "-o", str(tmp_path / "cc.yaml"), "--json"],
    )
    assert r.exit_code == 0, r.output
    assert (tmp_path / "cc.yaml").is_file()
    r = CliRunner().invoke(app, ["calibrate", "export", str(pa), "--to", "matlab"])
    assert r.exit_code == 1 and "--to" in r.output
    assert CliRunner().invoke(app, ["calibrate", "export", "--help"]).exit_code == 0
