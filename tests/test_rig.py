from pathlib import Path

import numpy as np
import pytest
import yaml

from inspect_cli.errors import InputDataError, SchemaError
from inspect_cli.geometry import pose_error
from inspect_cli.kinematics import T_vehicle_sensor, joints_from_readings
from inspect_cli.rig import load_rig, rig_to_dict, save_rig
from inspect_cli.simulate.rigs import nominal_rig, true_rig

CALIB = Path(__file__).resolve().parents[1] / "calib"


def test_rig_round_trips_through_yaml(tmp_path):
    rig = true_rig(np.random.default_rng(5))
    p = save_rig(rig, tmp_path / "rig.yaml")
    back = load_rig(p)
    for name, tr in rig.transforms.items():
        r, t = pose_error(back.T(name), tr.matrix)
        assert r < 1e-9 and t < 1e-12
    assert back.cameras == rig.cameras
    assert np.allclose(back.T("T_left_right") @ rig.T("T_right_left"), np.eye(4))


def test_calib_nominal_rig_is_the_simulators_nominal_rig():
    assert rig_to_dict(load_rig(CALIB / "nominal-rig.yaml")) == rig_to_dict(nominal_rig())


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(schema_version=7), "schema_version"),
        (lambda d: d["cameras"]["left"].pop("intrinsics"), "intrinsics"),
        (lambda d: d["transforms"]["T_boom_left"].update(matrix=[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "rigid"),
        (lambda d: d["transforms"]["T_boom_left"]["matrix"][0].__setitem__(3, float("nan")), "NaN"),
        (lambda d: d["cameras"]["left"].update(distortion_model="kb8"), "distortion_model"),
        (lambda d: d.pop("boom_joint"), "boom_joint"),
    ],
)
def test_bad_rig_files_name_the_problem(tmp_path, edit, message):
    d = rig_to_dict(nominal_rig())
    edit(d)
    p = tmp_path / "rig.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(SchemaError, match=message):
        load_rig(p)


def test_missing_rig_and_missing_camera(tmp_path):
    with pytest.raises(InputDataError, match="--rig"):
        load_rig(tmp_path / "nope.yaml")
    d = rig_to_dict(nominal_rig())
    d["cameras"].pop("right")
    (tmp_path / "r.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(SchemaError, match="no camera 'right'"):
        load_rig(tmp_path / "r.yaml", require=("right",))


def test_camera_looks_down_and_forward_under_the_boom():
    rig = nominal_rig()
    j = joints_from_readings(rig, [0.0], [20.0], [10.0], [-100.0])
    T = T_vehicle_sensor(rig, j, "left")[0]
    z_axis = T[:3, 2]
    assert z_axis[2] < -0.7 and z_axis[0] > 0.4  # about 55 degrees below the horizon, forward
    boom_lidar = T_vehicle_sensor(rig, j, "lidar_boom")[0][:3, 3]
    assert boom_lidar[2] > 1.0 and T[2, 3] > 2.0
