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
    # What was read must save again (plain Python numbers only: yaml.safe_dump refuses numpy scalars).
    again = load_rig(save_rig(back, tmp_path / "again.yaml"))
    assert rig_to_dict(again) == rig_to_dict(back)
    assert np.allclose(back.T("T_left_right") @ rig.T("T_right_left"), np.eye(4))


def test_calib_nominal_rig_is_the_simulators_nominal_rig():
    assert rig_to_dict(load_rig(CALIB / "nominal-rig.yaml")) == rig_to_dict(nominal_rig())


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(schema_version=7), "schema_version"),
        (lambda d: d["cameras"]["left"].pop("intrinsics"), "intrinsics"),
        (
            lambda d: d["transforms"]["T_boom_left"].update(
                matrix=[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
            ),
            "rigid",
        ),
        (lambda d: d["transforms"]["T_boom_left"]["matrix"][0].__setitem__(3, float("nan")), "NaN"),
        (lambda d: d["cameras"]["left"].update(distortion_model="kb8"), "distortion_model"),
        (lambda d: d.pop("boom_joint"), "boom_joint"),
        (
            lambda d: d["transforms"]["T_boom_left"].update(
                matrix=[[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
            ),
            "reflection",
        ),
        (lambda d: d["boom_joint"].update(axis_direction_cabin=[0, 0, 0]), "zero vector"),
        (lambda d: d["boom_joint"].update(imu_offset_deg="abc"), "imu_offset_deg"),
        (lambda d: d["lidars"].update(lidar_boom=5), "lidar 'lidar_boom' must be a mapping"),
        (lambda d: d["lidars"]["lidar_boom"].update(range_sigma_m=0.0), "range_sigma_m must be > 0"),
        (lambda d: d["cameras"].update(left=5), "must be a mapping"),
        (lambda d: d["cameras"]["left"].update(resolution=[640]), "resolution"),
        (lambda d: d["arm"].update(boom_length_m="long"), "boom_length_m"),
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
    with pytest.raises(InputDataError, match="rig file not found.*`rig=PATH`"):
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
    # Mounted 75 degrees below the boom, which is raised 20 degrees: 55 degrees below the horizon, forward.
    assert abs(np.degrees(np.arcsin(-z_axis[2])) - 55.0) < 1e-6 and z_axis[0] > 0
    boom_lidar = T_vehicle_sensor(rig, j, "lidar_boom")[0][:3, 3]
    assert boom_lidar[2] > 1.0 and T[2, 3] > 2.0


def test_bad_site_yaml_and_dem_files_name_the_problem(tmp_path):
    from inspect_cli.io.dem import read_dem
    from inspect_cli.site import load_site

    (tmp_path / "site.yaml").write_text("schema_version: 1\nT_site_vehicle: identity\n")
    with pytest.raises(SchemaError, match="T_site_vehicle"):
        load_site(tmp_path)
    np.savez(
        tmp_path / "d.npz",
        grid='{"x0_m": 0}',
        crs="",
        tags="{}",
        band_names=np.array(["elevation"]),
        band_elevation=np.zeros((2, 2)),
    )
    with pytest.raises(InputDataError, match="d.npz"):
        read_dem(tmp_path / "d.npz")
    grid = '{"x0_m": 0, "y0_m": 0, "cell_m": 1, "nx": 3, "ny": 2}'
    np.savez(
        tmp_path / "e.npz",
        grid=grid,
        crs="",
        tags="{}",
        band_names=np.array(["elevation"]),
        band_elevation=np.zeros((4, 4)),
    )
    with pytest.raises(InputDataError, match="shape"):
        read_dem(tmp_path / "e.npz")


def test_grid_sample_is_exact_on_planes_up_to_the_last_cell_centre():
    from inspect_cli.io.dem import Grid

    g = Grid(10.0, -2.0, 0.5, 4, 3)
    X, Y = g.centers()
    z = 2.0 * X - 3.0 * Y + 1.0
    assert np.allclose(g.sample(z, X.ravel(), Y.ravel()), z.ravel())
    x = np.array([X.min() - 0.01, X.max() + 0.01, 11.1])
    y = np.array([0.0, 0.0, Y.max() + 0.01])
    assert np.isnan(g.sample(z, x, y)).all()


def test_outputs_get_ordinary_permissions(tmp_path):
    import os
    import stat

    from inspect_cli.rig import save_rig

    p = save_rig(nominal_rig(), tmp_path / "rig.yaml")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask
