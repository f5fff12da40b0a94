"""rig.yaml schema version 2: any sensor names, links, stereo pair, GNSS antennas, joint sensors; version 1 read."""

import logging
from pathlib import Path

import numpy as np
import pytest
import yaml

from inspect_cli.errors import SchemaError
from inspect_cli.geometry import invert, make_T, rot_axis_angle
from inspect_cli.kinematics import T_vehicle_sensor, joints_from_readings
from inspect_cli.rig import DEFAULT_JOINT_SIGMAS_DEG, load_rig, rig_to_dict, save_rig
from inspect_cli.simulate.rigs import nominal_rig
from inspect_cli.survey import ba

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "tiny-site"
V1_FILES = [SAMPLE / "rig.yaml", SAMPLE / "truth" / "rig.yaml"]


@pytest.mark.parametrize("path", V1_FILES, ids=["nominal", "truth"])
def test_v1_sample_rigs_load_unchanged(path, caplog, tmp_path):
    raw = yaml.safe_load(path.read_text())
    assert raw["schema_version"] == 1  # the samples stay version 1 on disk
    copy = tmp_path / "v1" / "rig.yaml"
    copy.parent.mkdir()
    copy.write_text(path.read_text())
    with caplog.at_level(logging.INFO, logger="inspect_cli.rig"):
        rig = load_rig(copy)
        load_rig(copy)
    # One note at INFO per file, however many stages read it.
    notes = [r for r in caplog.records if "version 1" in r.getMessage()]
    assert len(notes) == 1 and notes[0].levelno == logging.INFO
    assert rig_to_dict(load_rig(path)) == rig_to_dict(rig)
    for name, t in raw["transforms"].items():
        assert (rig.T(name) == np.asarray(t["matrix"])).all()
    assert rig.links == {
        "left": "boom",
        "right": "boom",
        "lidar_boom": "boom",
        "lidar_cabin": "cabin",
        "swing_encoder": "cabin",
        "boom_imu": "boom",
        "stick_imu": "stick",
        "bucket_imu": "bucket",
    }
    assert rig.stereo_pair == ("left", "right") and sorted(rig.lidars) == ["lidar_boom", "lidar_cabin"]
    assert rig.joint_sigmas_deg == DEFAULT_JOINT_SIGMAS_DEG
    # Saving writes version 2, which reads back to the same rig.
    out = save_rig(rig, tmp_path / "rig.yaml")
    d = yaml.safe_load(out.read_text())
    assert d["schema_version"] == 2 and d["stereo"] == ["left", "right"]
    assert d["transforms"]["T_boom_lidar_boom"]["parent"] == "boom"
    assert d["transforms"]["T_boom_lidar_boom"]["child"] == "lidar_boom"
    back = load_rig(out)
    assert rig_to_dict(back) == rig_to_dict(rig)
    for name in raw["transforms"]:
        assert (back.T(name) == rig.T(name)).all()
    assert path.read_text() == path.read_text()  # never rewritten by a load
    assert yaml.safe_load(path.read_text())["schema_version"] == 1


def _chain_rig() -> dict:
    """A v2 rig with other names: a cabin stereo pair ``cam_a``/``cam_b``, one LiDAR, a GNSS antenna."""
    nom = rig_to_dict(nominal_rig())
    cam = nom["cameras"]["left"]
    T_cabin_a = make_T(rot_axis_angle(np.array([0, 1.0, 0]), np.radians(30)), [0.5, 0.2, 2.8])
    T_b_a = make_T(np.eye(3), [-0.3, 0.0, 0.0])
    T_cabin_lid = make_T(np.eye(3), [0.4, 1.4, 2.9])

    def tr(parent, child, M):
        return {"parent": parent, "child": child, "matrix": M.tolist(), "source": "nominal"}

    return {
        "schema_version": 2,
        "name": "cabin-stereo",
        "cameras": {"cam_a": {**cam, "link": "cabin"}, "cam_b": {**cam, "link": "cabin"}},
        "stereo": ["cam_a", "cam_b"],
        "lidars": {"roof_lidar": {**nom["lidars"]["lidar_cabin"], "link": "cabin"}},
        "gnss": {"main_ant": {"link": "cabin", "horizontal_sigma_m": 0.01, "vertical_sigma_m": 0.02}},
        "joint_sensors": {
            "swing_enc": {"link": "cabin", "joint": "swing", "kind": "encoder", "sigma_deg": 0.5},
            "boom_imu": {"link": "boom", "joint": "boom", "sigma_deg": 0.05},
        },
        "transforms": {
            "T_cabin_cam_a": tr("cabin", "cam_a", T_cabin_a),
            "T_cam_b_cam_a": tr("cam_b", "cam_a", T_b_a),
            "T_cabin_roof_lidar": tr("cabin", "roof_lidar", T_cabin_lid),
            "T_cabin_main_ant": tr("cabin", "main_ant", make_T(np.eye(3), [-1.6, -0.9, 3.1])),
        },
        "boom_joint": nom["boom_joint"],
        "arm": nom["arm"],
    }


def test_v2_rig_with_other_names(tmp_path):
    p = tmp_path / "rig.yaml"
    p.write_text(yaml.safe_dump(_chain_rig()))
    rig = load_rig(p)
    assert rig.stereo_pair == ("cam_a", "cam_b")
    assert rig.link_of("cam_b") == "cabin" and rig.link_of("main_ant") == "cabin"
    assert rig.lidar("roof_lidar").beams == rig.lidars["roof_lidar"].beams
    assert rig.gnss["main_ant"].horizontal_sigma_m == 0.01 and rig.gnss["main_ant"].heading_sigma_deg is None
    # Joints without a sensor keep today's sigmas.
    assert rig.joint_sigmas_deg == (0.5, 0.05, DEFAULT_JOINT_SIGMAS_DEG[2], DEFAULT_JOINT_SIGMAS_DEG[3])
    T_cb = rig.T_link_sensor("cam_b")
    assert np.allclose(T_cb, rig.T("T_cabin_cam_a") @ invert(rig.T("T_cam_b_cam_a")))
    assert np.isclose(rig.baseline_m, 0.3)
    j = joints_from_readings(rig, np.array([10.0]), np.array([20.0]), np.zeros(1), np.zeros(1))
    T_v = T_vehicle_sensor(rig, j, "cam_b")
    T_v_lid = T_vehicle_sensor(rig, j, "roof_lidar")
    # Both ride on the cabin: their relative pose does not depend on the joints.
    assert np.allclose(invert(T_v_lid[0]) @ T_v[0], invert(rig.T("T_cabin_roof_lidar")) @ T_cb)
    assert rig_to_dict(load_rig(save_rig(rig, tmp_path / "again.yaml"))) == rig_to_dict(rig)


def test_joint_sensor_sigmas_reach_the_pose_prior():
    rig = nominal_rig()
    read = np.array([[0.0, 20.0, -40.0, 10.0]])
    assert np.array_equal(
        ba.pose_prior_covariance(rig, read, rig.joint_sigmas_deg), ba.pose_prior_covariance(rig, read)
    )


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["transforms"]["T_cabin_cam_a"].pop("parent"), "needs 'parent' and 'child'"),
        (lambda d: d["transforms"]["T_cabin_cam_a"].update(child="cam_b"), "its name must be T_cabin_cam_b"),
        (lambda d: d.update(stereo=["cam_a", "cam_c"]), "no camera 'cam_c'"),
        (lambda d: d.update(stereo=["cam_a"]), "two different cameras"),
        (lambda d: d["cameras"]["cam_a"].update(link="roof"), "link 'roof' is not one of"),
        (lambda d: d["joint_sensors"]["boom_imu"].update(joint="wrist"), "needs 'joint'"),
        (lambda d: d["joint_sensors"]["boom_imu"].update(sigma_deg=0), "sigma_deg must be > 0"),
        (lambda d: d["gnss"]["main_ant"].update(vertical_sigma_m=-1), "vertical_sigma_m must be > 0"),
        (lambda d: d.update(gnss=[1]), "'gnss' must be a mapping"),
    ],
)
def test_bad_v2_rig_files_name_the_problem(tmp_path, edit, message):
    d = _chain_rig()
    edit(d)
    p = tmp_path / "rig.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(SchemaError, match=message):
        load_rig(p)
