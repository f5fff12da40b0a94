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
    r = CliRunner().invoke(app, ["simulate", str(tmp_path / "x"), "--preset", "huge"])
    assert r.exit_code == 1 and "--preset: unknown preset 'huge'" in r.output
    (tmp_path / "file").write_text("")
    r = CliRunner().invoke(app, ["simulate", str(tmp_path / "file" / "site")])
    assert r.exit_code == 1 and "is a file" in r.output and "Traceback" not in r.output
    (tmp_path / "there").mkdir()
    r = CliRunner().invoke(app, ["simulate", str(tmp_path / "there")])
    assert r.exit_code == 1 and "(pass --force to replace it)" in r.output


def test_simulator_errors_name_parameters_and_the_cli_has_their_flags(tmp_path):
    import typer.main

    from inspect_cli.cli.main import app
    from inspect_cli.cli.simulate import FLAG_OF_PARAMETER
    from inspect_cli.errors import ParameterError

    for args, kwargs, parameter in (
        (("moon", "tiny", 0), {}, "scene"),
        (("flat", "huge", 0), {}, "preset"),
        (("flat", "tiny", 0), {"blur_fraction": 1.5}, "blur_fraction"),
        (("flat", "tiny", 0), {"dust_fraction": float("nan")}, "dust_fraction"),
    ):
        with pytest.raises(ParameterError, match=rf"SimConfig\.{parameter}\b") as err:
            config_for(*args, **kwargs)
        assert err.value.parameter == parameter and "--" not in str(err.value)
    (tmp_path / "there").mkdir()
    with pytest.raises(ParameterError, match=r"`force=True`") as err:
        simulate(tmp_path / "there", config_for("flat", "tiny", 0))
    assert err.value.parameter == "force"
    params = {opt for p in typer.main.get_command(app).commands["simulate"].params for opt in p.opts}
    assert set(FLAG_OF_PARAMETER.values()) <= params


def test_one_way_to_name_parameters_as_flags(caplog):
    """_common.as_flags: the notations library messages use for parameters, and what a command shows."""
    import logging

    from inspect_cli.cli._common import as_flags, library_words_as_flags
    from inspect_cli.errors import InputDataError

    flags = {"force": "--force", "surface": "--surface", "cell_size_m": "--cell", "workers": "--jobs"}
    assert (
        as_flags("exists (pass `force=True` to replace it)", flags) == "exists (pass --force to replace it)"
    )
    assert as_flags("choose one with `surface=NAME`", flags) == "choose one with --surface NAME"
    assert as_flags("PriorConfig.cell_size_m must be > 0", flags) == "--cell must be > 0"
    assert as_flags("`workers` must be >= 1", flags) == "--jobs must be >= 1"
    # a parameter the command has no flag for keeps the library's word (another map may have it)
    assert as_flags("`tilt_deg=3` and SimConfig.seed", flags) == "`tilt_deg=3` and SimConfig.seed"
    with pytest.raises(InputDataError, match=r"^bad --cell$"), library_words_as_flags(flags):
        raise InputDataError("bad PriorConfig.cell_size_m")
    with caplog.at_level(logging.WARNING), library_words_as_flags(flags):
        logging.getLogger("inspect_cli.prior.run").warning("raise `cell_size_m` to %s", "0.1")
    assert "raise --cell to 0.1" in caplog.text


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
    # The sample predates rig_kind and sensor_names (its rig is the standard one, its names today's).
    later = {"rig_kind": "standard", "sensor_names": []}
    assert {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.items()} == {
        k: stored.get(k, later.get(k)) for k in cfg
    }


# --- georeferenced sites (issue 14): --crs, --site-origin, survey/gnss.csv ---------------------------

GEO_SEED = 5
SWEREF = "EPSG:3006"
ORIGIN = (674_000.0, 6_580_000.0, 30.0, 37.0)
TILT_DEG = (1.0, -1.5)
GEOREF_ONLY = {
    "site.yaml",
    "rig.yaml",
    "design/design.xml",
    "truth/rig.yaml",
    "truth/asbuilt.tif",
    "truth/design.tif",
    "survey/gnss.csv",
    "truth/gnss.csv",
    "truth/control.csv",  # in site coordinates (issue 19)
    "truth/placement.yaml",
    "truth/asbuilt_vehicle.tif",
    "truth/design_vehicle.tif",
}
"""The files a CRS adds or changes; every other file of the site must be the same byte for byte."""


def _geo_site(tmp_path_factory, name: str, **georef) -> Path:
    from inspect_cli.simulate.run import georef_for

    out = tmp_path_factory.mktemp(name) / "site"
    simulate(
        out, config_for("smooth-slope", "tiny", GEO_SEED, calibration=False), georef=georef_for(**georef)
    )
    return out


@pytest.fixture(scope="module")
def vehicle_site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("vehicle") / "site"
    simulate(out, config_for("smooth-slope", "tiny", GEO_SEED, calibration=False))
    return out


@pytest.fixture(scope="module")
def georef_site(tmp_path_factory) -> Path:
    """SWEREF 99 TM, tilted 1 deg / -1.5 deg, every placement error on."""
    return _geo_site(tmp_path_factory, "georef", crs=SWEREF, site_origin=ORIGIN, tilt_deg=TILT_DEG)


@pytest.fixture(scope="module")
def exact_site(tmp_path_factory) -> Path:
    """Level, vehicle x due grid north, origin on the 5 cm grid, no placement error: site cells fall on vehicle cells."""
    return _geo_site(
        tmp_path_factory, "exact", crs=SWEREF, site_origin="674000,6580000,30,0", placement_error=0.0
    )


def _placement(site: Path) -> dict:
    import yaml

    d = yaml.safe_load((site / "truth" / "placement.yaml").read_text())
    d["T_site_vehicle"] = np.array(d["T_site_vehicle"])
    d["T_cabin_gnss"] = np.array(d["T_cabin_gnss"])
    return d


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _predicted_fixes(site: Path, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The primary antenna (site units) and baseline azimuth (deg) at ``t_s`` from truth/placement.yaml and
    the true swing: p = M_site_vehicle (Rz(swing) t_cabin_gnss), placement.py's model."""
    from inspect_cli.geometry import rot_z
    from inspect_cli.georef import load_crs
    from inspect_cli.simulate.config import SimConfig, sweep_swing_deg

    tp = _placement(site)
    k = 1.0 / load_crs(tp["crs"], "x").metres_per_unit
    T, T_cg = tp["T_site_vehicle"], tp["T_cabin_gnss"]
    R = rot_z(np.radians(sweep_swing_deg(SimConfig(), t_s)))
    a = np.einsum("nij,j->ni", R, T_cg[:3, 3])
    d = np.einsum("nij,j->ni", R, T_cg[:3, 0]) @ T[:3, :3].T
    return (k * a) @ T[:3, :3].T + T[:3, 3], np.degrees(np.arctan2(d[:, 0], d[:, 1]))


def test_gnss_swing_is_the_rendered_trajectory(vehicle_site):
    """The swing the fixes are computed from is the one the frames were rendered at (truth/joints.csv)."""
    from inspect_cli.simulate.config import SimConfig, sweep_swing_deg

    tj = read_table(vehicle_site / "truth" / "joints.csv", ("timestamp_s", "swing_deg"))
    np.testing.assert_allclose(sweep_swing_deg(SimConfig(), tj["timestamp_s"]), tj["swing_deg"], atol=1e-7)


def test_georeferenced_site_loads_with_its_crs_and_site_grid(georef_site):
    from inspect_cli.landxml import read_landxml

    s = load_site(georef_site)
    assert s.crs == SWEREF and s.site_crs.horizontal_unit == "metre"
    assert s.T_site_vehicle_sigma == {"horizontal_m": 0.02, "vertical_m": 0.03, "heading_deg": 0.1}
    dem = read_dem(georef_site / "truth" / "asbuilt.tif")
    assert dem.crs == SWEREF and dem.tags["frame"] == "site" and dem.grid.cell_m == 0.05
    X, Y = dem.grid.centers()
    ok = np.isfinite(dem.elevation)
    # The 15 x 18 m truth around the vehicle origin: cell centres within 25 m of (674,000, 6,580,000).
    assert np.hypot(X[ok] - ORIGIN[0], Y[ok] - ORIGIN[1]).max() < 25
    assert 29.0 < np.nanmedian(dem.elevation) < 32.0
    f = read_landxml(georef_site / "design" / "design.xml")
    assert f.crs == SWEREF and f.linear_unit == "meter"
    assert np.abs(f.surfaces[0].points[:, :2].mean(0) - ORIGIN[:2]).max() < 20
    nominal, true = load_rig(georef_site / "rig.yaml"), load_rig(georef_site / "truth" / "rig.yaml")
    d = true.T("T_cabin_gnss")[:3, 3] - nominal.T("T_cabin_gnss")[:3, 3]
    assert 0 < np.abs(d).max() < 5 * 0.02  # lever arm perturbed by 2 cm per axis


def test_site_yaml_placement_is_the_truth_with_its_stated_error(georef_site):
    """site.yaml's T_site_vehicle = the true one + the drawn error, read back to 1e-9 m at northing 6.58e6."""
    import math

    s, tp = load_site(georef_site), _placement(georef_site)
    T, e = tp["T_site_vehicle"], tp["site_yaml_error"]
    np.testing.assert_allclose(
        s.T_site_vehicle[:3, 3] - T[:3, 3],
        [e["easting_m"], e["northing_m"], e["height_m"]],
        rtol=0,
        atol=1e-9,
    )
    az = lambda M: math.degrees(math.atan2(M[1, 0], M[0, 0]))  # noqa: E731 - the x axis's yaw
    assert az(T) - az(s.T_site_vehicle) == pytest.approx(e["heading_deg"], abs=1e-9)
    assert s.T_site_vehicle[2, :3] == pytest.approx(T[2, :3], abs=1e-12)  # the tilt is the true one
    assert abs(az(T) - (90.0 - ORIGIN[3])) < 1e-9


def test_survey_inputs_are_the_same_with_and_without_crs(vehicle_site, georef_site):
    a, b = _files(vehicle_site), _files(georef_site)
    assert set(b) - set(a) <= GEOREF_ONLY and set(a) <= set(b)
    changed = sorted(p for p in a if a[p] != b[p])
    assert set(changed) <= GEOREF_ONLY, changed
    assert any(p.startswith("survey/left/") for p in a) and any(p.startswith("survey/lidar/") for p in a)
    assert b["truth/asbuilt_vehicle.tif"] == a["truth/asbuilt.tif"]


def test_site_truth_is_the_vehicle_truth_resampled(vehicle_site, georef_site):
    """truth/asbuilt.tif of the CRS site is the no-CRS truth moved by the true placement (site_frame)."""
    from inspect_cli.site_frame import resample_dem, similarity

    tp = _placement(georef_site)
    site = read_dem(georef_site / "truth" / "asbuilt.tif")
    with np.errstate(invalid="ignore"):
        again = resample_dem(
            read_dem(vehicle_site / "truth" / "asbuilt.tif"),
            similarity(tp["T_site_vehicle"]),
            site.grid,
            SWEREF,
        )
    ok = np.isfinite(site.elevation)
    assert ok.mean() > 0.4 and np.array_equal(ok, np.isfinite(again.elevation))
    # float32 of heights near 30 m: steps of 2e-6 m.
    np.testing.assert_allclose(site.elevation[ok], again.elevation[ok], rtol=0, atol=4e-6)


def test_site_truth_resampled_back_is_the_vehicle_truth(vehicle_site, exact_site):
    """With the site grid on the vehicle grid (azimuth 0, origin on a 5 cm node), the way back is exact."""
    from inspect_cli.site_frame import invert_similarity, resample_dem, similarity

    tp = _placement(exact_site)
    vehicle = read_dem(vehicle_site / "truth" / "asbuilt.tif")
    site = read_dem(exact_site / "truth" / "asbuilt.tif")
    with np.errstate(invalid="ignore"):
        back = resample_dem(site, invert_similarity(similarity(tp["T_site_vehicle"])), vehicle.grid, None)
    ok = np.isfinite(back.elevation) & np.isfinite(vehicle.elevation)
    assert ok.mean() > 0.9
    # Heights near 30 m in float32 (2e-6 m steps) there, near 0-2 m here: a few float32 steps of 30 m.
    np.testing.assert_allclose(back.elevation[ok], vehicle.elevation[ok], rtol=0, atol=8e-6)


def test_gnss_fixes_lie_on_the_predicted_arc_within_the_noise(georef_site):
    """Residuals of the fixes from the arc predicted by truth/placement.yaml: white noise plus one bias walk."""
    from inspect_cli.io.gnss import read_gnss

    tp = _placement(georef_site)
    st = tp["settings"]
    fx = read_gnss(georef_site / "survey" / "gnss.csv")
    assert len(fx) == 621 and fx.t_s[0] == -1.0 and fx.t_s[-1] == pytest.approx(61.0)  # 10 Hz, 1 s margins
    assert set(fx.fix) == {"rtk_fixed"}
    p, az = _predicted_fixes(georef_site, fx.t_s)
    r = np.concatenate([fx.enh - p, ((fx.heading_deg - az + 180) % 360 - 180)[:, None]], axis=1)
    white = np.array(
        [st["gnss_white_horizontal_m"]] * 2 + [st["gnss_white_vertical_m"], st["gnss_white_heading_deg"]]
    )
    bias = np.array(
        [st["gnss_bias_horizontal_m"]] * 2 + [st["gnss_bias_vertical_m"], st["gnss_bias_heading_deg"]]
    )
    # Successive differences cancel the slow bias: their std / sqrt(2) is the white noise (620 samples: +-6 %
    # at 2 sigma; the walk's step, std * sqrt(0.1 s / 300 s), adds under 0.1 %).
    np.testing.assert_allclose(np.std(np.diff(r, axis=0), axis=0) / np.sqrt(2), white, rtol=0.1)
    # One sweep holds one draw of the bias (std about 1.1 x the figure over the 62 s after 300 s of walk):
    # the RMS lies between the white noise and sqrt(white^2 + (3.3 bias)^2).
    rms = np.sqrt(np.mean(r**2, axis=0))
    assert np.all(rms > 0.9 * white) and np.all(rms < np.sqrt(white**2 + (3.3 * bias) ** 2))
    stated = np.sqrt(white**2 + bias**2)
    np.testing.assert_allclose(fx.sigma_enh[0], stated[:3], atol=5e-5)  # written to 0.1 mm
    assert fx.sigma_heading_deg[0] == pytest.approx(stated[3], abs=1e-6)


def test_gnss_fixes_are_exactly_on_the_arc_without_placement_error(exact_site):
    from inspect_cli.io.gnss import read_gnss

    fx = read_gnss(exact_site / "survey" / "gnss.csv")
    p, az = _predicted_fixes(exact_site, fx.t_s)
    assert np.abs(fx.enh - p).max() < 1e-4  # written to 0.1 mm
    assert np.abs((fx.heading_deg - az + 180) % 360 - 180).max() < 1e-6
    np.testing.assert_allclose(fx.sigma_enh[0], [0.0141, 0.0141, 0.025], atol=1e-9)  # still the nominal ones
    s = load_site(exact_site)
    np.testing.assert_array_equal(s.T_site_vehicle, _placement(exact_site)["T_site_vehicle"])
    assert s.T_site_vehicle_sigma == {"horizontal_m": 0.02, "vertical_m": 0.03, "heading_deg": 0.1}  # nominal
    np.testing.assert_array_equal(
        load_rig(exact_site / "rig.yaml").T("T_cabin_gnss"),
        load_rig(exact_site / "truth" / "rig.yaml").T("T_cabin_gnss"),
    )


def _placement_error(fit, T_true: np.ndarray, units_per_m: float) -> tuple[float, float, float]:
    import math

    d = (fit.T_site_vehicle[:3, 3] - T_true[:3, 3]) / units_per_m
    yaw = lambda M: math.degrees(math.atan2(M[1, 0], M[0, 0]))  # noqa: E731
    return math.hypot(d[0], d[1]), abs(d[2]), abs((yaw(fit.T_site_vehicle) - yaw(T_true) + 180) % 360 - 180)


def _within_3_sigma(fit, T_true: np.ndarray, units_per_m: float) -> None:
    h, v, a = _placement_error(fit, T_true, units_per_m)
    # Horizontal: a 2-D error of two axes with sigma s each exceeds 3.44 s with probability 0.27 %.
    assert (
        h < 3.44 * fit.sigma_horizontal_m and v < 3 * fit.sigma_vertical_m and a < 3 * fit.sigma_heading_deg
    )


def test_fit_placement_recovers_the_true_placement_from_the_simulated_fixes(georef_site):
    """The survey's placement fit on survey/gnss.csv with the true swing and mount, tilt from site.yaml."""
    import logging

    from inspect_cli.io.gnss import read_gnss
    from inspect_cli.placement import fit_placement

    s, tp = load_site(georef_site), _placement(georef_site)
    truth = read_table(georef_site / "truth" / "gnss.csv", ("timestamp_s", "swing_deg"))
    logging.disable(logging.WARNING)
    try:
        fit = fit_placement(
            read_gnss(s.gnss_csv),
            truth["timestamp_s"],
            truth["swing_deg"],
            0.0,
            tp["T_cabin_gnss"],
            s.site_crs,
            s.T_site_vehicle[:3, :3],
        )
    finally:
        logging.disable(logging.NOTSET)
    assert not fit.level_assumed and fit.fixes_used == 621
    _within_3_sigma(fit, tp["T_site_vehicle"], 1.0)


@pytest.mark.parametrize(
    "crs,origin", [(SWEREF, ORIGIN), ("EPSG:2229", (6_500_000.0, 1_850_000.0, 300.0, 120.0))]
)
def test_fit_placement_within_3_sigma_over_seeds(crs, origin, tmp_path):
    """The GNSS part alone (no rendering) for 8 seeds: each fit within 3 sigma of the truth."""
    from inspect_cli.placement import fit_placement
    from inspect_cli.simulate import gnss as sim_gnss
    from inspect_cli.simulate.config import SimConfig, georef_for
    from inspect_cli.simulate.site_coords import draw_placement

    cfg, geo = SimConfig(), georef_for(crs, origin, tilt_deg=(0.5, 2.0))
    for seed in range(8):
        rng = np.random.default_rng([seed, 14])
        pl = draw_placement(geo, rng)
        t = sim_gnss.fix_times_s(cfg, geo)
        truth = sim_gnss.antenna_truth(cfg, t, pl.M_site_vehicle, pl.T_cabin_gnss)
        fx = sim_gnss.simulate_fixes(truth, geo, pl.units_per_m, rng, tmp_path / "gnss.csv")
        fit = fit_placement(
            fx, t, truth.swing_deg, 0.0, pl.T_cabin_gnss, pl.crs, pl.T_site_vehicle_stated[:3, :3]
        )
        _within_3_sigma(fit, pl.T_site_vehicle, pl.units_per_m)


def test_us_feet_site_through_the_cli(tmp_path):
    """EPSG:2229 (US survey feet): coordinates, cells and the LandXML unit in feet; the arc's radius scales."""
    import json

    from typer.testing import CliRunner

    from inspect_cli.cli.main import app
    from inspect_cli.io.gnss import read_gnss
    from inspect_cli.landxml import read_landxml

    out = tmp_path / "ft"
    r = CliRunner().invoke(
        app,
        [
            "-q",
            "simulate",
            str(out),
            "--seed",
            "2",
            "--crs",
            "EPSG:2229",
            "--site-origin",
            "6500000,1850000,300,120",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["crs"] == "EPSG:2229" and summary["gnss_fixes"] == 621
    ft = 3937 / 1200  # US survey feet per metre
    s, tp = load_site(out), _placement(out)
    assert s.site_crs.horizontal_unit == "US survey foot" and tp["units"]["per_metre"] == pytest.approx(ft)
    dem = read_dem(out / "truth" / "asbuilt.tif")
    assert dem.crs == "EPSG:2229" and dem.grid.cell_m == pytest.approx(0.05 * ft)
    # Terrain heights of 0-2 m above a 300 ft origin.
    assert 299.0 < np.nanmin(dem.elevation) and np.nanmax(dem.elevation) < 300 + 2.5 * ft
    f = read_landxml(out / "design" / "design.xml")
    assert f.linear_unit == "USSurveyFoot" and f.crs == "EPSG:2229"
    # The antenna's horizontal distance from the swing axis, in feet: sqrt(tx^2 + ty^2) of T_cabin_gnss x 3.28.
    fx = read_gnss(out / "survey" / "gnss.csv")
    T, t_cg = tp["T_site_vehicle"], tp["T_cabin_gnss"][:3, 3]
    radius = np.linalg.norm((fx.enh - T[:3, 3])[:, :2], axis=1)
    assert np.median(radius) == pytest.approx(np.hypot(t_cg[0], t_cg[1]) * ft, abs=3 * 0.015 * ft)
    assert np.median(fx.enh[:, 2] - T[2, 3]) == pytest.approx(t_cg[2] * ft, abs=3 * 0.025 * ft)
    assert fx.sigma_enh[0, 0] == pytest.approx(0.01414 * ft, abs=1e-4)


@pytest.mark.parametrize(
    "args,flag,words",
    [
        (["--crs", "EPSG:999999", "--site-origin", "1,2,3,4"], "--crs", "not a CRS pyproj knows"),
        (["--crs", "EPSG:4326", "--site-origin", "1,2,3,4"], "--crs", "geographic"),
        (["--site-origin", "674000,6580000,30,37"], "--site-origin", "without --crs"),
        (["--crs", SWEREF], "--site-origin", "is required with --crs"),
        (["--crs", SWEREF, "--site-origin", "674000,6580000,30"], "--site-origin", "E,N,H,YAW_DEG"),
        (["--crs", SWEREF, "--site-origin", "674000,north,30,37"], "--site-origin", "E,N,H,YAW_DEG"),
        (["--crs", SWEREF, "--site-origin", "1,2,3,4", "--tilt", "40,0"], "--tilt", "exceeds"),
        (
            ["--crs", SWEREF, "--site-origin", "1,2,3,4", "--placement-error", "-1"],
            "--placement-error",
            ">= 0",
        ),
        (["--crs", SWEREF, "--site-origin", "1,2,3,4", "--gnss-rate", "0"], "--gnss-rate", "(0, 100]"),
        (["--placement-error", "0"], "--placement-error", "without --crs"),
    ],
)
def test_cli_simulate_bad_georef_input(tmp_path, args, flag, words):
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    r = CliRunner().invoke(app, ["simulate", str(tmp_path / "x"), *args])
    assert r.exit_code == 1 and flag in r.output and words in r.output, r.output
    assert "Traceback" not in r.output and "GeorefConfig" not in r.output
    assert not (tmp_path / "x").exists() and not list(tmp_path.iterdir())


def test_georef_errors_name_their_fields():
    from inspect_cli.errors import ParameterError
    from inspect_cli.simulate.config import georef_for

    assert georef_for(None) is None
    for kwargs, parameter in (
        ({"crs": "EPSG:4326", "site_origin": (0, 0, 0, 0)}, "crs"),
        ({"crs": SWEREF}, "site_origin"),
        ({"crs": None, "tilt_deg": (1, 1)}, "tilt_deg"),
        ({"crs": SWEREF, "site_origin": (0, 0, 0, float("nan"))}, "site_origin"),
        ({"crs": SWEREF, "site_origin": (0, 0, 0, 0), "gnss_rate_hz": float("nan")}, "gnss_rate_hz"),
    ):
        with pytest.raises(ParameterError, match=rf"GeorefConfig\.{parameter}\b") as err:
            georef_for(**kwargs)
        assert err.value.parameter == parameter and "--" not in str(err.value)
