"""The simulator checked against itself: geometry, photometry, LiDAR and the design file."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from inspect_cli.geometry import invert, make_T, transform_points
from inspect_cli.io.dem import grid_mesh, read_dem
from inspect_cli.io.pcd import read_pcd
from inspect_cli.io.tables import read_frames, read_scans, read_table
from inspect_cli.kinematics import Joints, T_vehicle_sensor
from inspect_cli.rig import load_rig
from inspect_cli.simulate.run import config_for, simulate
from inspect_cli.simulate.scenes import SCENES, design_height, make_terrain
from inspect_cli.simulate.sensors import CameraRenderer, RayScene
from inspect_cli.site import load_site


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "site"
    simulate(out, config_for("smooth-slope", "tiny", 3))
    return out


def _true_poses(site: Path) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    t = read_table(site / "truth" / "poses.csv", ("frame", "left_tx_m"))
    q = np.stack([t["left_qx"], t["left_qy"], t["left_qz"], t["left_qw"]], axis=1)
    return make_T(
        Rotation.from_quat(q).as_matrix(), np.stack([t["left_tx_m"], t["left_ty_m"], t["left_tz_m"]], axis=1)
    )


def test_site_layout_and_determinism(site, tmp_path):
    s = load_site(site)
    assert s.name.startswith("smooth-slope-tiny")
    frames = read_frames(s.frames_csv)
    assert len(frames) == 12
    for col in ("left_image", "right_image"):
        for rel in frames[col]:
            assert (site / "survey" / rel).is_file()
    load_rig(site / "rig.yaml", require=("left", "right", "T_boom_left", "T_right_left"))
    again = tmp_path / "again"
    simulate(again, config_for("smooth-slope", "tiny", 3, calibration=False))
    a = cv2.imread(str(site / "survey" / frames["left_image"][5]), cv2.IMREAD_UNCHANGED)
    b = cv2.imread(str(again / "survey" / frames["left_image"][5]), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(a, b), "same seed must give the same images"


def test_nominal_rig_differs_from_truth_by_cad_errors(site):
    from inspect_cli.geometry import pose_error

    nom, true = load_rig(site / "rig.yaml"), load_rig(site / "truth" / "rig.yaml")
    r, t = pose_error(nom.T("T_boom_left"), true.T("T_boom_left"))
    assert 0.5 < r < 2.0 and 0.005 < t < 0.1


def test_ray_cast_pixels_reproject_through_the_camera_model(site):
    """Rendering and Camera.project agree to 1e-3 px, lens distortion included."""
    rig = load_rig(site / "truth" / "rig.yaml")
    cam = rig.camera("left")
    terrain = make_terrain("smooth-slope", 0.05, np.random.default_rng(0))
    scene = RayScene()
    scene.add(*grid_mesh(terrain.grid, terrain.asbuilt_m), 0)
    T_v_c = _true_poses(site)[4]
    rays = CameraRenderer(cam).rays_cam
    hit = scene.cast(T_v_c[:3, 3][None], rays @ T_v_c[:3, :3].T)
    assert np.isfinite(hit["t"]).mean() > 0.99
    ok = np.isfinite(hit["t"])
    p_v = T_v_c[:3, 3] + (rays @ T_v_c[:3, :3].T)[ok] * hit["t"][ok, None]
    uv, front = cam.project(transform_points(invert(T_v_c), p_v))
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    expect = np.stack([u.ravel(), v.ravel()], 1)[ok]
    assert front.all()
    # float32 ray casting limits this to about 1e-3 px.
    assert np.abs(uv - expect).max() < 5e-3


def _patches(img, uv, r=4):
    offs = np.arange(-r, r + 1)
    ox, oy = np.meshgrid(offs, offs)
    mx = (uv[:, 0, None, None] + ox).astype(np.float32)
    my = (uv[:, 1, None, None] + oy).astype(np.float32)
    P = cv2.remap(img.astype(np.float32), mx.reshape(len(uv), -1), my.reshape(len(uv), -1), cv2.INTER_LINEAR)
    P = P.reshape(len(uv), -1)
    P = P - P.mean(1, keepdims=True)
    return P / (np.linalg.norm(P, axis=1, keepdims=True) + 1e-9)


def test_truth_points_land_on_the_same_texture_in_left_and_right(site):
    """A truth surface point projected into both true cameras lands on the same rendered texture (high NCC)."""
    rig = load_rig(site / "truth" / "rig.yaml")
    dem = read_dem(site / "truth" / "asbuilt.tif")
    frames = read_frames(site / "survey" / "frames.csv")
    T_v_l = _true_poses(site)[6]
    T_v_r = T_v_l @ rig.T("T_left_right")
    rng = np.random.default_rng(1)
    x, y = rng.uniform(4.5, 6.5, 4000), rng.uniform(-1.5, 1.5, 4000)
    p = np.stack([x, y, dem.grid.sample(dem.elevation, x, y)], 1)
    p = p[np.isfinite(p[:, 2])]
    uvl, _ = rig.camera("left").project(transform_points(invert(T_v_l), p))
    uvr, _ = rig.camera("right").project(transform_points(invert(T_v_r), p))
    L = cv2.imread(str(site / "survey" / frames["left_image"][6]), 0)
    R = cv2.imread(str(site / "survey" / frames["right_image"][6]), 0)
    h, w = L.shape
    inside = (uvl[:, 0] > 6) & (uvl[:, 0] < w - 7) & (uvl[:, 1] > 6) & (uvl[:, 1] < h - 7)
    inside &= (uvr[:, 0] > 6) & (uvr[:, 0] < w - 7) & (uvr[:, 1] > 6) & (uvr[:, 1] < h - 7)
    assert inside.sum() > 200
    a, b = _patches(L, uvl[inside]), _patches(R, uvr[inside])
    ncc = (a * b).sum(1)
    shifted = (a * _patches(R, uvr[inside] + [3.0, 0.0])).sum(1)
    assert np.median(ncc) > 0.8
    assert np.median(ncc) - np.median(shifted) > 0.3


def test_lidar_returns_lie_on_the_asbuilt_surface_within_noise(site):
    rig = load_rig(site / "truth" / "rig.yaml")
    dem = read_dem(site / "truth" / "asbuilt.tif")
    scans = read_scans(site / "survey" / "lidar" / "scans.csv")
    tj = read_table(site / "truth" / "lidar_joints.csv", ("scan", "swing_deg"))
    dz_all, labels = [], []
    for i in range(len(scans)):
        sensor = scans["sensor"][i]
        pts = read_pcd(site / "survey" / "lidar" / scans["file"][i])
        p = np.stack([pts["x"], pts["y"], pts["z"]], 1)
        r = np.linalg.norm(p, axis=1)
        p = p * ((r - rig.lidars[sensor].range_offset_m) / r)[:, None]
        j = Joints(
            *(
                np.radians(np.atleast_1d(tj[c][i]))
                for c in ("swing_deg", "boom_deg", "stick_deg", "bucket_deg")
            )
        )
        p_v = transform_points(T_vehicle_sensor(rig, j, sensor)[0], p)
        label = np.load(site / "truth" / "lidar_labels" / scans["file"][i].replace(".pcd", ".npy"))
        labels.append(label)
        dz_all.append(p_v[:, 2] - dem.grid.sample(dem.elevation, p_v[:, 0], p_v[:, 1]))
    dz, label = np.concatenate(dz_all), np.concatenate(labels)
    assert (label == 1).any(), "the LiDARs must see the excavator's own body"
    body_dz = dz[(label == 1) & np.isfinite(dz)]
    assert np.median(np.abs(body_dz)) > 0.3
    dz = dz[(label == 0) & np.isfinite(dz)]
    sigma = rig.lidars["lidar_boom"].range_sigma_m
    # Range noise projects onto the vertical by the cosine of the incidence, so |dz| <= 3 sigma for nearly all
    # terrain return (grazing rays on slopes add a little: a horizontal error times the slope).
    assert np.median(np.abs(dz)) < 0.7 * sigma
    assert (np.abs(dz) < 3 * sigma).mean() > 0.97


def test_design_landxml_round_trips(site):
    from inspect_cli.landxml import read_landxml

    f = read_landxml(site / "design" / "design.xml")
    (surf,) = f.surfaces
    assert f.metres_per_unit == 1.0
    z = design_height("smooth-slope", surf.points[:, 0], surf.points[:, 1])
    assert np.abs(surf.points[:, 2] - z).max() < 1e-4  # written with 0.1 mm precision
    assert surf.faces.shape[0] > 1000


@pytest.mark.parametrize("scene", SCENES)
def test_every_scene_departs_from_its_design_like_earthwork(scene):
    t = make_terrain(scene, 0.05, np.random.default_rng(0))
    x0, x1, y0, y1 = t.roi
    X, Y = t.grid.centers()
    m = (X > x0) & (X < x1) & (Y > y0) & (Y < y1)
    d = (t.asbuilt_m - t.design_m)[m]
    assert 0.005 < np.median(np.abs(d)) < 0.08
    assert d.max() > 0.03 and d.min() < -0.02


def test_cli_simulate_help_and_bad_scene(tmp_path):
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    r = CliRunner().invoke(app, ["simulate", "--help"])
    assert r.exit_code == 0 and "--scene" in r.output
    r = CliRunner().invoke(app, ["simulate", str(tmp_path / "x"), "--scene", "moon"])
    assert r.exit_code == 1 and "--scene" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "x").exists()
    r = CliRunner().invoke(app, ["simulate", str(tmp_path / "x"), "--blur-fraction", "2"])
    assert r.exit_code == 1 and "--blur-fraction" in r.output
    (tmp_path / "file").write_text("")
    r = CliRunner().invoke(app, ["simulate", str(tmp_path / "file" / "site")])
    assert r.exit_code == 1 and "is a file" in r.output and "Traceback" not in r.output


def test_committed_sample_site_is_valid_and_current():
    """samples/tiny-site is what `make sample` makes with the current presets (regenerate it when they change)."""
    from dataclasses import asdict

    root = Path(__file__).resolve().parents[1] / "samples" / "tiny-site"
    site = load_site(root)
    frames = read_frames(site.frames_csv)
    assert all((root / "survey" / p).is_file() for p in frames["left_image"] + frames["right_image"])
    load_rig(site.rig_path, require=("left", "right", "T_boom_left", "T_right_left"))
    cfg = asdict(config_for("smooth-slope", "tiny", 0))
    stored = site.meta["simulated"]
    assert {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.items()} == {
        k: stored[k] for k in cfg
    }
