"""`inspect ingest` and `inspect export-bag`: recordings to site folders and back.

The round trip (export-bag, ingest, then prior and survey on both sites) must give the same survey:
the images, PCD points and joint readings go through the recording bit for bit, so the tolerance is the
comparison's own (1e-9 m), far below the 0.001 cm asked for.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from inspect_cli.errors import InputDataError, ParameterError
from inspect_cli.ingest.bagwriter import BagWriter, cloud_points
from inspect_cli.ingest.config import ROLES, RoleConfig, config_from
from inspect_cli.ingest.joints import positions_rad, readings_deg
from inspect_cli.ingest.messages import decode_cloud, decode_image
from inspect_cli.ingest.sync import interpolate, match_stereo
from inspect_cli.io.pcd import read_pcd
from inspect_cli.io.tables import read_frames, read_scans

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "samples" / "tiny-site"
TRUTH_RIG = TINY / "truth" / "rig.yaml"


def _inspect(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(
        [sys.executable, "-m", "inspect_cli.cli.main", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if check:
        assert r.returncode == 0, r.stderr
    return r


def _survey(site: Path, out: Path) -> dict:
    """`inspect prior` + `inspect survey` with the site's truth rig; survey.json and the DEM's elevation."""
    _inspect("-q", "prior", site, "--rig", TRUTH_RIG, "-o", out / "prior.tif")
    _inspect("-q", "survey", site, "--rig", TRUTH_RIG, "--prior", out / "prior.tif", "-o", out / "survey")
    return _survey_outputs(out / "survey")


def _survey_outputs(survey: Path) -> dict:
    """survey.json, the DEM's elevation and poses.csv's lines of the survey folder ``survey``."""
    import rasterio

    with rasterio.open(survey / "dem.tif") as ds:
        z = ds.read(ds.descriptions.index("elevation") + 1).astype(np.float64)
    poses = (survey / "poses.csv").read_text().splitlines()
    return {"json": json.loads((survey / "survey.json").read_text()), "z": z, "poses": poses}


@pytest.fixture(scope="module")
def original_survey(sample_survey) -> dict:
    """The sample's own survey with its truth rig (conftest's sample_survey, made once for the session)."""
    return _survey_outputs(sample_survey.survey)


def _export_ingest(tmp: Path, fmt: str, bag_inside: bool = False) -> tuple[Path, dict]:
    bag = tmp / ("tiny.bag" if fmt == "ros1" else "tiny")
    r = _inspect(
        "-q", "export-bag", TINY, "-o", bag, "--format", fmt, "--config-out", tmp / "ingest.yaml", "--json"
    )
    exported = json.loads(r.stdout)
    src = next(bag.glob("*.mcap")) if bag_inside else bag
    r = _inspect(
        "-q", "ingest", src, "-o", tmp / "site", "--rig", TRUTH_RIG, "--config", tmp / "ingest.yaml", "--json"
    )
    return tmp / "site", {"export": exported, "ingest": json.loads(r.stdout)}


def _same_survey_inputs(site: Path) -> None:
    a, b = read_frames(TINY / "survey" / "frames.csv"), read_frames(site / "survey" / "frames.csv")
    got, want = ((d / "survey" / "frames.csv").read_text().split("\n", 1) for d in (site, TINY))
    # The same rows; the header names the image columns after the cameras (the sample keeps the old names).
    assert got[1] == want[1] and got[0] == want[0].replace("left_image,right_image", "image_left,image_right")
    for k in range(len(a)):
        for c in ("left_image", "right_image"):
            x = cv2.imread(str(TINY / "survey" / a[c][k]), cv2.IMREAD_UNCHANGED)
            y = cv2.imread(str(site / "survey" / b[c][k]), cv2.IMREAD_UNCHANGED)
            assert y.dtype == np.uint8 and np.array_equal(x, y)
    sa, sb = (
        read_scans(TINY / "survey" / "lidar" / "scans.csv"),
        read_scans(site / "survey" / "lidar" / "scans.csv"),
    )
    assert sa["sensor"] == sb["sensor"]
    for c in ("swing_deg", "boom_deg", "stick_deg", "bucket_deg"):
        assert np.array_equal(sa[c], sb[c])
    # A scan at a frame's instant is stamped 1 us earlier (one joint stream, two readings): within 1 us.
    assert np.abs(sa["timestamp_s"] - sb["timestamp_s"]).max() <= 1.0e-6 + 1e-12
    for fa, fb in zip(sa["file"], sb["file"], strict=True):
        p, q = read_pcd(TINY / "survey" / "lidar" / fa), read_pcd(site / "survey" / "lidar" / fb)
        assert set(p) == set(q)
        for k in p:
            assert np.array_equal(p[k], q[k], equal_nan=True)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_round_trip_gives_the_same_survey(tmp_path, fmt, original_survey):
    site, info = _export_ingest(tmp_path, fmt)
    assert (
        info["ingest"]["frames"] == 12 and info["ingest"]["scans"] == 12 and info["ingest"]["kind"] == "site"
    )
    assert info["ingest"]["dropped"] == {}
    _same_survey_inputs(site)
    got = _survey(site, tmp_path / "run")
    a, b = original_survey, got
    assert b["json"]["frames_used"] == a["json"]["frames_used"]
    assert b["poses"][0] == a["poses"][0] and len(b["poses"]) == len(a["poses"])
    for k in ("frames", "features", "tracks", "points", "cells", "dense_observations"):
        assert b["json"][k] == a["json"][k], k
    for k, v in a["json"]["residual_rms_px"].items():
        assert abs(b["json"]["residual_rms_px"][k] - v) <= 1e-9, k
    za, zb = a["z"], b["z"]
    assert np.array_equal(np.isnan(za), np.isnan(zb))
    # 0.001 cm asked for; the inputs are bit-identical, so the DEMs agree to rounding.
    assert np.nanmax(np.abs(za - zb)) <= 1e-5
    used = [ln.split(",")[0] for ln in b["poses"][1:]]
    assert used == [ln.split(",")[0] for ln in a["poses"][1:]]


def test_ros2_sqlite3_and_a_plain_mcap_file_read_the_same(tmp_path):
    site, _ = _export_ingest(tmp_path / "db3", "sqlite3")
    _same_survey_inputs(site)
    site, _ = _export_ingest(tmp_path / "mcap", "mcap", bag_inside=True)
    _same_survey_inputs(site)


def test_list_topics(tmp_path):
    from inspect_cli.ingest.bag import list_topics

    _inspect("-q", "export-bag", TINY, "-o", tmp_path / "b.bag", "--format", "ros1")
    r = _inspect("-q", "ingest", tmp_path / "b.bag", "--list", "--json")
    d = json.loads(r.stdout)
    topics = {t["topic"]: t for t in d["topics"]}
    assert topics["/camera/left/image_raw/compressed"]["count"] == 12
    assert topics["/camera/left/image_raw/compressed"]["type"] == "sensor_msgs/msg/CompressedImage"
    assert topics["/lidar_boom/points"]["type"] == "sensor_msgs/msg/PointCloud2"
    # 12 frames over 60 s: 11 intervals of 60/11 s.
    assert topics["/camera/left/image_raw/compressed"]["rate_hz"] == pytest.approx(11 / 60, rel=1e-5)
    js = topics["/joint_states"]
    assert js["rate_hz"] == pytest.approx(50, rel=0.05)
    assert d["duration_s"] == pytest.approx(60.0, abs=0.05)
    assert list_topics([tmp_path / "b.bag"]).messages == d["messages"]


def test_cli_help():
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    runner = CliRunner()
    for cmd, flag in (("ingest", "--joint"), ("export-bag", "--format")):
        res = runner.invoke(app, [cmd, "--help"])
        assert res.exit_code == 0 and flag in res.output


# Messages ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def writer(tmp_path_factory):
    """A BagWriter for building messages (ROS 2 types), never written."""
    return BagWriter(tmp_path_factory.mktemp("w") / "unused", "mcap")


def test_decode_image_encodings_and_row_padding(writer):
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 256, (5, 7), dtype=np.uint8)
    got, png = decode_image(writer.image(1, grey, "mono8", "c", pad_px=3), "/t")
    assert np.array_equal(got, grey) and png is None
    g16 = grey.astype(np.uint16) * 256 + 77
    got, _ = decode_image(writer.image(1, g16, "mono16", "c", pad_px=1), "/t")
    assert np.array_equal(got, grey)
    bgr = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    want = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    assert np.array_equal(decode_image(writer.image(1, bgr, "bgr8", "c"), "/t")[0], want)
    assert np.array_equal(decode_image(writer.image(1, bgr[:, :, ::-1].copy(), "rgb8", "c"), "/t")[0], want)
    png_bytes = cv2.imencode(".png", grey)[1].tobytes()
    got, kept = decode_image(writer.compressed_image(1, png_bytes, "png", "c"), "/t")
    assert np.array_equal(got, grey) and kept == png_bytes
    from inspect_cli.ingest.messages import grey_png

    assert grey_png(writer.compressed_image(1, png_bytes, "png", "c")) == (7, 5, png_bytes)
    damaged = bytearray(png_bytes)
    damaged[len(damaged) // 2] ^= 0xFF  # inside IDAT: its CRC no longer matches
    assert grey_png(writer.compressed_image(1, bytes(damaged), "png", "c")) is None
    assert grey_png(writer.compressed_image(1, png_bytes[:-3], "png", "c")) is None
    assert grey_png(writer.compressed_image(1, cv2.imencode(".png", g16)[1].tobytes(), "png", "c")) is None
    assert grey_png(writer.image(1, grey, "mono8", "c")) is None
    jpg = cv2.imencode(".jpg", bgr)[1].tobytes()
    got, kept = decode_image(writer.compressed_image(1, jpg, "jpeg", "c"), "/t")
    assert got.shape == (5, 7) and kept is None
    with pytest.raises(InputDataError, match="/t.*yuv422"):
        decode_image(writer.image(1, grey, "yuv422", "c"), "/t")
    with pytest.raises(InputDataError, match="/t.*decoded"):
        decode_image(writer.compressed_image(1, b"not an image", "png", "c"), "/t")


def _cloud_msg(writer, rec: np.ndarray, bigendian: bool = False, row_pad: int = 0, height: int = 1):
    msg = writer.cloud(1, rec, "l")
    if bigendian or row_pad or height != 1:
        data = rec.astype(rec.dtype.newbyteorder(">")) if bigendian else rec
        raw = np.frombuffer(data.tobytes(), np.uint8).reshape(height, -1)
        raw = np.concatenate([raw, np.zeros((height, row_pad), np.uint8)], axis=1)
        msg = type(msg)(
            header=msg.header,
            height=height,
            width=len(rec) // height,
            fields=msg.fields,
            is_bigendian=bigendian,
            point_step=msg.point_step,
            row_step=raw.shape[1],
            data=raw.ravel().copy(),
            is_dense=False,
        )
    return msg


def test_decode_cloud_any_field_order_padding_and_types(writer):
    rng = np.random.default_rng(1)
    n = 12
    # Ouster-like: intensity first, then float64 z, uint16 ring, padding everywhere.
    dt = np.dtype(
        {
            "names": ["intensity", "x", "ring", "y", "z", "t"],
            "formats": ["<f4", "<f4", "<u2", "<f4", "<f8", "<u4"],
            "offsets": [0, 8, 12, 16, 24, 36],
            "itemsize": 48,
        }
    )
    rec = np.zeros(n, dt)
    for k in ("intensity", "x", "y", "z"):
        rec[k] = rng.normal(size=n)
    rec["ring"] = rng.integers(0, 64, n)
    for kw in ({}, {"bigendian": True}, {"row_pad": 5, "height": 3}):
        cols = decode_cloud(_cloud_msg(writer, rec, **kw), "/pts")
        assert set(cols) == {"x", "y", "z", "intensity", "ring"}
        for k in cols:
            assert np.array_equal(cols[k], rec[k].astype(np.float64)), (kw, k)
    pts = cloud_points({"x": rec["x"], "y": rec["y"], "z": rec["z"]})
    assert set(decode_cloud(writer.cloud(1, pts, "l"), "/p")) == {"x", "y", "z"}
    no_z = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("intensity", "<f4")])
    with pytest.raises(InputDataError, match="/pts.*no z field"):
        decode_cloud(writer.cloud(1, no_z, "l"), "/pts")


# Time and joints -----------------------------------------------------------------------------------


def test_stereo_pairs_never_pair_wrongly():
    ms = 1_000_000
    tl = np.arange(10, dtype=np.int64) * 100 * ms
    tr = tl + 2 * ms
    tr = np.delete(tr, 4)  # right image 4 lost
    tl = np.delete(tl, 7)  # left image 7 lost
    m = match_stereo(tl, tr, 5 * ms)
    assert m.unmatched_left == 1 and m.unmatched_right == 1
    assert np.all(np.abs(tr[m.right] - tl[m.left]) == 2 * ms)
    # A right image just outside the tolerance is not taken.
    m = match_stereo(np.array([0]), np.array([6 * ms]), 5 * ms)
    assert m.left.size == 0
    # Two left images near one right: the nearer one gets it.
    m = match_stereo(np.array([0, 3 * ms]), np.array([2 * ms]), 5 * ms)
    assert m.left.tolist() == [1] and m.unmatched_left == 1


def test_interpolate_exact_at_samples_and_gaps():
    t = np.array([0, 10, 20, 100], dtype=np.int64)
    v = np.array([[1.0], [3.0], [7.0], [9.0]])
    out, ok = interpolate(t, v, np.array([10, 15, 20, 50, 100, -1, 101]), max_gap_ns=15)
    assert ok.tolist() == [True, True, True, False, True, False, False]
    assert out[0, 0] == 3.0 and out[1, 0] == 5.0 and out[2, 0] == 7.0 and out[4, 0] == 9.0
    assert np.isnan(out[3, 0])
    # Exact at a sample for values no linear formula would give back exactly.
    vals = np.random.default_rng(2).normal(size=(50, 4)) * 100
    ts = np.cumsum(np.random.default_rng(3).integers(1, 10**7, 50))
    got, ok = interpolate(ts, vals, ts, 10**8)
    assert ok.all() and np.array_equal(got, vals)


def test_joint_roles_absolute_to_relative_and_back():
    rng = np.random.default_rng(4)
    r = np.column_stack(
        [
            rng.uniform(-90, 90, 20),
            rng.uniform(0, 40, 20),
            rng.uniform(-20, 20, 20),
            rng.uniform(-120, -60, 20),
        ]
    )
    roles = {
        "swing": RoleConfig("s", sign=-1.0, offset_deg=3.0),
        "boom": RoleConfig("b", offset_deg=-1.5),
        "stick": RoleConfig("k", absolute=True),
        "bucket": RoleConfig("u", sign=-1.0, absolute=True),
    }
    p = positions_rad(r, roles, boom_offset_deg=0.7)
    assert np.allclose(readings_deg(p, roles, 0.7), r, atol=1e-10)
    # An absolute stick pitch is the boom's true angle plus the relative stick angle.
    assert np.allclose(np.degrees(p[:, 2]), r[:, 1] + 0.7 + r[:, 2], atol=1e-10)
    plain = {k: RoleConfig(k) for k in ROLES}
    assert np.allclose(readings_deg(np.radians(r), plain, 5.0), r, atol=1e-12)


def test_config_keys_and_errors(tmp_path):
    c = config_from({"joints": {"topic": "/j", "swing": {"name": "sw", "sign": -1}, "bucket": "bk"}})
    assert c.roles["swing"].name == "sw" and c.roles["swing"].sign == -1 and c.roles["bucket"].name == "bk"
    assert c.roles["boom"].name == "boom" and c.stereo_tolerance_s == 0.005
    with pytest.raises(InputDataError, match="unknown key"):
        config_from({"imgs": {}})
    with pytest.raises(InputDataError, match="joints.swing.sign"):
        config_from({"joints": {"swing": {"sign": 2}}})
    with pytest.raises(InputDataError, match="joints.swing.absolute"):
        config_from({"joints": {"swing": {"absolute": True}}})
    with pytest.raises(ParameterError, match="CRS"):
        config_from({"gnss": "/fix"})
    with pytest.raises(ParameterError, match="end_s"):
        config_from({"time": {"start_s": 5, "end_s": 1}})
    assert math.isclose(config_from({"time": {"stereo_tolerance_s": 0.01}}).stereo_tolerance_s, 0.01)


# GNSS ----------------------------------------------------------------------------------------------

UTM32 = "EPSG:32632"


def _arc_fixes(
    t_s: np.ndarray, swing_deg: np.ndarray, centre_en=(500123.4, 5300456.7), yaw_deg=30.0, arm=(-1.2, 0.9)
):
    """Antenna positions (grid E, N) on the arc about the swing axis, and the cabin's grid heading (deg)."""
    a = np.radians(yaw_deg + swing_deg)
    e = centre_en[0] + np.cos(a) * arm[0] - np.sin(a) * arm[1]
    n = centre_en[1] + np.sin(a) * arm[0] + np.cos(a) * arm[1]
    return e, n, np.mod(90.0 - np.degrees(a), 360.0)


def _site_with_gnss(tmp: Path) -> Path:
    """A copy of the tiny site's survey with a 10 Hz survey/gnss.csv in UTM 32N (a no-fix row, a row without heading)."""
    import shutil

    import yaml

    from inspect_cli.io.gnss import GNSS_COLUMNS
    from inspect_cli.io.tables import write_table

    site = tmp / "gnss-site"
    shutil.copytree(TINY / "survey", site / "survey")
    shutil.copy(TINY / "rig.yaml", site / "rig.yaml")
    meta = yaml.safe_load((TINY / "site.yaml").read_text())
    meta["gnss"] = {
        "file": "survey/gnss.csv",
        "crs": UTM32,
        "units": "metre",
        "heights": "orthometric",
        "geoid_separation_m": 47.25,
    }
    (site / "site.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    t = np.arange(0, 601) * 0.1
    swing = -30 + 60 * (1 - np.cos(np.pi * t / 60)) / 2
    e, n, hd = _arc_fixes(t, swing)
    rows = []
    for k in range(t.size):
        fix = 2 if k != 37 else -1
        row = [t[k], f"{e[k]:.4f}", f"{n[k]:.4f}", 512.25 + 0.01 * k, hd[k], fix, 0.012, 0.018, 0.025, 0.15]
        if fix < 0:
            row[1:5] = [float("nan")] * 4
            row[6:] = [float("nan")] * 4
        if k == 50:
            row[4] = row[9] = float("nan")
        rows.append(row)
    write_table(site / "survey" / "gnss.csv", GNSS_COLUMNS, rows)
    return site


def test_gnss_round_trip(tmp_path):
    from inspect_cli.ingest.gnss import read_gnss

    site = _site_with_gnss(tmp_path)
    bag = tmp_path / "g"
    _inspect("-q", "export-bag", site, "-o", bag, "--format", "mcap", "--config-out", tmp_path / "c.yaml")
    r = _inspect(
        "ingest", bag, "-o", tmp_path / "in", "--rig", TRUTH_RIG, "--config", tmp_path / "c.yaml", "--json"
    )
    s = json.loads(r.stdout)
    assert s["kind"] == "site" and s["frames"] == 12
    # One no-fix row among RTK fixes: reported.
    assert any("1 of 601 fixes are not RTK (1 no fix)" in w for w in s["warnings"])
    a, b = read_gnss(site / "survey" / "gnss.csv"), read_gnss(tmp_path / "in" / "survey" / "gnss.csv")
    assert len(a) == len(b) == 601
    assert np.array_equal(a["fix"], b["fix"])
    assert np.abs(a["timestamp_s"] - b["timestamp_s"]).max() < 1e-9
    # The row recorded without a heading gets one interpolated from its neighbours 0.1 s away.
    assert np.isnan(a["heading_deg"][50]) and b["heading_deg"][50] == pytest.approx(
        (a["heading_deg"][49] + a["heading_deg"][51]) / 2, abs=1e-6
    )
    assert b["sigma_heading_deg"][50] == pytest.approx(0.15)
    a["heading_deg"][50] = b["heading_deg"][50]
    a["sigma_heading_deg"][50] = b["sigma_heading_deg"][50]
    # Coordinates are written to 0.1 mm; the round trip itself is ~1e-9 m.
    for c, tol in (("easting", 1.01e-4), ("northing", 1.01e-4), ("height", 1e-9), ("heading_deg", 1e-7)):
        assert np.array_equal(np.isnan(a[c]), np.isnan(b[c])), c
        assert np.nanmax(np.abs(a[c] - b[c])) < tol, c
    for c in ("sigma_easting", "sigma_northing", "sigma_height", "sigma_heading_deg"):
        assert np.nanmax(np.abs(a[c] - b[c])) < 1e-9, c
    meta = __import__("yaml").safe_load((tmp_path / "in" / "site.yaml").read_text())
    assert meta["gnss"]["crs"] == UTM32 and meta["gnss"]["heights"] == "orthometric"
    assert meta["survey"]["gnss"] == "survey/gnss.csv"


def _snyder_utm(lat_deg, lon_deg, zone):
    """Transverse Mercator by Snyder's series (USGS PP 1395, eqs. 8-9 to 8-11), WGS 84, northern UTM zone:
    easting, northing and the point scale factor k. Truncated at A**6: well under 0.1 mm within 3 deg."""
    a, f, k0 = 6378137.0, 1 / 298.257223563, 0.9996
    e2 = f * (2 - f)
    ep2 = e2 / (1 - e2)
    phi, lam = np.radians(lat_deg), np.radians(lon_deg)
    lam0 = np.radians(-183 + 6 * zone)
    N = a / np.sqrt(1 - e2 * np.sin(phi) ** 2)
    T = np.tan(phi) ** 2
    C = ep2 * np.cos(phi) ** 2
    A = (lam - lam0) * np.cos(phi)
    M = a * (
        (1 - e2 / 4 - 3 * e2**2 / 64 - 5 * e2**3 / 256) * phi
        - (3 * e2 / 8 + 3 * e2**2 / 32 + 45 * e2**3 / 1024) * np.sin(2 * phi)
        + (15 * e2**2 / 256 + 45 * e2**3 / 1024) * np.sin(4 * phi)
        - (35 * e2**3 / 3072) * np.sin(6 * phi)
    )
    x = k0 * N * (A + (1 - T + C) * A**3 / 6 + (5 - 18 * T + T**2 + 72 * C - 58 * ep2) * A**5 / 120)
    y = k0 * (
        M
        + N
        * np.tan(phi)
        * (
            A**2 / 2
            + (5 - T + 9 * C + 4 * C**2) * A**4 / 24
            + (61 - 58 * T + T**2 + 600 * C - 330 * ep2) * A**6 / 720
        )
    )
    k = k0 * (
        1
        + (1 + C) * A**2 / 2
        + (5 - 4 * T + 42 * C + 13 * C**2 - 28 * ep2) * A**4 / 24
        + (61 - 148 * T + 16 * T**2) * A**6 / 720
    )
    return x + 500000.0, y, k


def _real_bag(shared_data) -> Path:
    bag = shared_data / "rosbag-robot-localization" / "test1.bag"
    if not bag.is_file():
        pytest.skip("test1.bag is absent")
    return bag


def test_real_ros1_bag_fixes_in_utm19n(shared_data, tmp_path):
    """The robot_localization test bag's 989 NavSatFix, projected with pyproj, against Snyder's series."""
    from inspect_cli.ingest.bag import Recording
    from inspect_cli.ingest.collect import collect
    from inspect_cli.ingest.gnss import project_fixes, site_crs

    bag = _real_bag(shared_data)
    cfg = config_from({"gnss": {"topic": "/fix", "heading": "/imu/data"}, "crs": "EPSG:32619"})
    with Recording([bag]) as rec:
        got = collect(rec, cfg, tmp_path, {})
    assert got.fixes.stamps_ns.size == 989
    v = got.fixes.values
    assert v["lat_deg"][0] == pytest.approx(42.375812) and v["status"][0] == 1
    track = project_fixes(got.fixes, got.headings, site_crs("EPSG:32619"), None, 10**9)
    assert any("989 of 989 fixes are not RTK (989 SBAS)" in w for w in track.warnings)
    assert any("ellipsoidal" in w for w in track.warnings)
    e, n, k = _snyder_utm(v["lat_deg"], v["lon_deg"], 19)
    assert np.abs(track.easting - e).max() < 1e-3 and np.abs(track.northing - n).max() < 1e-3
    # Equal east and north variances stay equal through the turn; the scale factor shrinks them.
    sig = np.sqrt(v["cov_enu_m2"][:, 0, 0])
    assert np.allclose(track.sigma_easting, sig * k, rtol=1e-7)
    assert np.allclose(track.sigma_height, np.sqrt(v["cov_enu_m2"][:, 2, 2]))
    assert np.array_equal(track.height, v["height_m"])
    # The heading: ENU yaw to grid azimuth with the convergence, checked by a finite difference on Snyder's grid.
    d = 1e-6
    e1, n1, _ = _snyder_utm(v["lat_deg"] + d, v["lon_deg"], 19)
    north_grid_az = np.degrees(np.arctan2(e1 - e, n1 - n))  # grid azimuth of true north = -convergence
    yaw = np.interp(
        got.fixes.stamps_ns, got.headings.stamps_ns, np.unwrap(got.headings.values["yaw_enu_rad"])
    )
    want = np.mod(90.0 - np.degrees(yaw) + north_grid_az, 360.0)
    diff = np.abs((track.heading_deg - want + 180.0) % 360.0 - 180.0)
    assert diff.max() < 1e-4
    assert north_grid_az.mean() == pytest.approx(
        1.447, abs=0.01
    )  # west of zone 19's meridian: grid north is east of true


def test_geographic_crs_is_refused(tmp_path):
    from inspect_cli.ingest.gnss import site_crs

    with pytest.raises(ParameterError, match="geographic"):
        site_crs("EPSG:4326")
    r = _inspect(
        "ingest",
        TINY,
        "-o",
        tmp_path / "x",
        "--rig",
        TRUTH_RIG,
        "--gnss",
        "/fix",
        "--crs",
        "EPSG:4326",
        check=False,
    )
    assert r.returncode == 1 and "geographic" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


# Sweeps and stations ------------------------------------------------------------------------------

A_EN, B_EN = (500100.0, 5300400.0), (500130.0, 5300410.0)
ARM = (-1.2, 0.9)  # the antenna in the cabin frame, m


def _two_station_truth(t: np.ndarray):
    """Swing (deg), vehicle yaw (deg), swing-axis position (E, N) and moving flag at times ``t``.

    0-5 s idle, 5-65 s sweep -30 -> 30, 65-70 idle at A; 70-100 s drive to B (yaw 30 -> 60 deg,
    swing held at 30); 100-105 idle, 105-165 s sweep 30 -> -30, 165-170 s idle at B.
    """
    u = lambda a, b: np.clip((t - a) / (b - a), 0, 1)  # noqa: E731
    ease = lambda x: (1 - np.cos(np.pi * x)) / 2  # noqa: E731
    swing = np.where(t < 100, -30 + 60 * ease(u(5, 65)), 30 - 60 * ease(u(105, 165)))
    d = ease(u(70, 100))
    yaw = 30 + 30 * d
    e = A_EN[0] + (B_EN[0] - A_EN[0]) * d
    n = A_EN[1] + (B_EN[1] - A_EN[1]) * d
    return swing, yaw, e, n, (t > 70) & (t < 100)


def _write_two_station_bag(
    path: Path, fmt: str = "mcap", gnss: bool = True, heading: bool = True, odom: bool = False
):
    rng = np.random.default_rng(7)
    E = 1_800_000_000 * 10**9
    img = cv2.imencode(".png", np.tile(np.arange(320, dtype=np.uint8), (180, 1)))[1].tobytes()
    crs = None
    if gnss:
        from inspect_cli.ingest.gnss import site_crs

        crs = site_crs(UTM32)
    events = []
    with BagWriter(path, fmt) as w:
        tj = np.arange(0, 170.0001, 0.02)
        sw, _, _, _, _ = _two_station_truth(tj)
        read = sw + rng.normal(0, 0.05, tj.size)
        for k, t in enumerate(tj):
            st = E + int(round(t * 1e9))
            pos = np.radians([read[k], 20.0, 10.0, -100.0])
            events.append(
                (st, "/joints", w.joint_state(st, ["swing", "boom", "stick", "bucket"], pos, "/joints"))
            )
        for t in np.arange(0.5, 170, 1.0):  # a stereo frame a second
            st = E + int(round(t * 1e9))
            events.append((st, "/l", w.compressed_image(st, img, "png", "l", "/l")))
            events.append((st + 2_000_000, "/r", w.compressed_image(st + 2_000_000, img, "png", "r", "/r")))
        if gnss:
            tg = np.arange(0, 170.0001, 0.1)
            sw, yaw, e, n, _ = _two_station_truth(tg)
            a = np.radians(yaw + sw)
            pe = e + np.cos(a) * ARM[0] - np.sin(a) * ARM[1] + rng.normal(0, 0.01, tg.size)
            pn = n + np.sin(a) * ARM[0] + np.cos(a) * ARM[1] + rng.normal(0, 0.01, tg.size)
            lat, lon = crs.wgs84_from_grid(pe, pn)
            gamma, _ = crs.projection_factors(lat, lon)
            grid_heading = 90.0 - np.degrees(a) + rng.normal(0, 0.1, tg.size)
            yaw_enu = np.radians(90.0 - (grid_heading + gamma))
            cov = np.diag([1e-4, 1e-4, 4e-4])
            for k, t in enumerate(tg):
                st = E + int(round(t * 1e9))
                events.append((st, "/fix", w.navsat_fix(st, lat[k], lon[k], 300.0, 2, cov, "/fix")))
                if heading:
                    events.append(
                        (st, "/heading", w.imu_heading(st, yaw_enu[k], np.radians(0.1) ** 2, "/heading"))
                    )
        if odom:
            to = np.arange(0, 170.0001, 0.1)
            *_, moving = _two_station_truth(to)
            for k, t in enumerate(to):
                st = E + int(round(t * 1e9))
                events.append((st, "/odom", w.odometry(st, 1.05 * moving[k], 0.0, "/odom")))
        for st, topic, msg in sorted(events, key=lambda x: x[0]):
            w.write(topic, st + 1_000_000, msg)
    return path


def _two_station_args(gnss=True, heading=True, odom=False) -> list[str]:
    a = ["--image", "left=/l", "--image", "right=/r", "--joints", "/joints"]
    if gnss:
        a += ["--gnss", "/fix", "--crs", UTM32]
    if heading:
        a += ["--heading", "/heading"]
    if odom:
        a += ["--odom", "/odom"]
    return a


@pytest.mark.parametrize(
    "what",
    [
        dict(gnss=True, heading=True),
        dict(gnss=True, heading=False),
        dict(gnss=False, heading=False, odom=True),
    ],
)
def test_two_stations_become_a_job(tmp_path, what):
    import yaml

    from inspect_cli.ingest.gnss import read_gnss
    from inspect_cli.site import load_site

    bag = _write_two_station_bag(tmp_path / "two", **what)
    r = _inspect(
        "-q", "ingest", bag, "-o", tmp_path / "job", "--rig", TRUTH_RIG, *_two_station_args(**what), "--json"
    )
    s = json.loads(r.stdout)
    assert s["kind"] == "job" and s["stations"] == 2
    job = yaml.safe_load((tmp_path / "job" / "site.yaml").read_text())
    assert job["kind"] == "job" and job["stations"] == ["station-01", "station-02"]
    assert job["crs"] == (UTM32 if what["gnss"] else None)
    # Frames a second apart at t + 0.5 s; the drive (70-100 s) eases in and out. A frame whose swing axis
    # is more than the tolerance (5 cm) plus the GNSS noise (3 x 1 cm) from its station must go; one
    # within a few centimetres cannot be told from standing still.
    tf = np.arange(0.5, 170, 1.0)
    _, _, e, n, _ = _two_station_truth(tf)
    off = np.minimum(np.hypot(e - A_EN[0], n - A_EN[1]), np.hypot(e - B_EN[0], n - B_EN[1]))
    moving = s["dropped"]["frames while moving"]
    assert np.count_nonzero(off > 0.08) <= moving <= np.count_nonzero(off > 0)
    for k, st in enumerate(s["per_station"]):
        site = load_site(tmp_path / "job" / st["name"])
        f = read_frames(site.frames_csv)
        t = f["timestamp_s"] + st["start_s"]
        assert len(f) == st["frames"] >= 60
        _, _, e, n, _ = _two_station_truth(t)
        want = (A_EN, B_EN)[k]
        assert np.hypot(e - want[0], n - want[1]).max() < 0.08
        if what["gnss"]:
            meta = yaml.safe_load((site.root / "site.yaml").read_text())
            axis = meta["gnss"]["swing_axis"]
            # 1 cm GNSS noise over ~600 fixes, the heading's 0.1 deg (1.5 mm at the antenna) or the
            # swing readings' 0.05 deg: the axis to a few millimetres.
            assert math.hypot(axis["easting"] - want[0], axis["northing"] - want[1]) < 0.01
            assert axis["antenna_radius"] == pytest.approx(math.hypot(*ARM), abs=0.01)
            g = read_gnss(site.root / "survey" / "gnss.csv")
            assert len(g) == st["fixes"] > 500


def test_real_robot_drives_and_its_fixes_are_not_rtk(shared_data, tmp_path):
    """The Husky drives all along (a pause of ~11 s at 240 s is shorter than a sweep): no stationary sweep."""
    from inspect_cli.ingest.bag import Recording
    from inspect_cli.ingest.collect import collect
    from inspect_cli.ingest.config import StationConfig
    from inspect_cli.ingest.gnss import project_fixes, site_crs
    from inspect_cli.ingest.stations import segment

    bag = _real_bag(shared_data)
    for extra in ([], ["--odom", "/husky_velocity_controller/odom"]):
        r = _inspect(
            "ingest",
            bag,
            "-o",
            tmp_path / "x",
            "--rig",
            TRUTH_RIG,
            "--gnss",
            "/fix",
            "--crs",
            "EPSG:32619",
            *extra,
            check=False,
        )
        assert r.returncode == 1 and "Traceback" not in r.stderr
        assert "no stationary sweep" in r.stderr and "989 of 989 fixes are not RTK" in r.stderr
        assert not (tmp_path / "x").exists()
    cfg = config_from({"gnss": "/fix", "odometry": "/husky_velocity_controller/odom", "crs": "EPSG:32619"})
    with Recording([bag]) as rec:
        got = collect(rec, cfg, tmp_path, {})
    tr = project_fixes(got.fixes, None, site_crs("EPSG:32619"), None, 10**9)
    en = np.stack([tr.easting, tr.northing], 1)
    sig = np.hypot(tr.sigma_easting, tr.sigma_northing) / np.sqrt(2)
    by_gnss = segment(StationConfig(), tr.t_ns, en, sig, np.zeros(len(tr)))
    o = got.odometry
    by_odom = segment(
        StationConfig(),
        odom_t_ns=o.stamps_ns,
        odom_speed_mps=o.values["speed_mps"],
        odom_yaw_rate_rad_s=o.values["yaw_rate_rad_s"],
    )
    for seg in (by_gnss, by_odom):
        assert seg.sweeps == ()
        assert seg.moving_s == pytest.approx((seg.span_ns[1] - seg.span_ns[0]) / 1e9)
    # With a shorter sweep allowed, the odometry finds the pause.
    short = segment(
        StationConfig(min_duration_s=5),
        odom_t_ns=o.stamps_ns,
        odom_speed_mps=o.values["speed_mps"],
        odom_yaw_rate_rad_s=o.values["yaw_rate_rad_s"],
    )
    assert len(short.sweeps) >= 1 and all(5 <= s.duration_s < 20 for s in short.sweeps)


# Bad input ----------------------------------------------------------------------------------------

E0 = 1_800_000_000 * 10**9


def _mini_bag(
    path: Path,
    fmt="ros1",
    sizes=None,
    cloud_fields=("x", "y", "z"),
    joint_t=None,
    joint_names=None,
    unstamped=False,
):
    """A 5-frame recording: left/right PNGs, a JointState a frame, a cloud a frame; pieces can be broken."""
    sizes = sizes or [(320, 180)] * 5
    joint_t = joint_t if joint_t is not None else [0.1 * k for k in range(5)]
    names = joint_names or ["swing", "boom", "stick", "bucket"]
    ev = []
    with BagWriter(path, fmt) as w:
        for k, (wd, ht) in enumerate(sizes):
            st = E0 + int(0.1e9 * k)
            png = cv2.imencode(".png", np.full((ht, wd), 100, np.uint8))[1].tobytes()
            ev.append((st, "/l", w.compressed_image(st, png, "png", "l", "/l")))
            ev.append((st + 10**6, "/r", w.compressed_image(st + 10**6, png, "png", "r", "/r")))
            pts = np.zeros(4, dtype=[(f, "<f4") for f in cloud_fields])
            ev.append((st, "/pts", w.cloud(st, pts, "lidar", "/pts")))
        for k, t in enumerate(joint_t):
            st = 0 if unstamped else E0 + int(round(t * 1e9))
            # Receive times always increase: only the header stamps may go back.
            ev.append((E0 + int(0.1e9 * k) + 5, "/j", w.joint_state(st, names, np.zeros(len(names)), "/j")))
        for t, topic, msg in sorted(ev, key=lambda e: e[0]):
            w.write(topic, t + 2 * 10**6, msg)
    return path


MINI = ["--image", "left=/l", "--image", "right=/r", "--lidar", "lidar_boom=/pts", "--joints", "/j"]


def _fails(tmp_path: Path, bag, *args, match: str) -> str:
    out = tmp_path / "out"
    r = _inspect(
        "ingest",
        *([bag] if not isinstance(bag, list) else bag),
        "-o",
        out,
        "--rig",
        TRUTH_RIG,
        *args,
        check=False,
    )
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "error:" in r.stderr
    assert match in r.stderr, r.stderr
    # Nothing half-written: no output, no temporary folder beside it.
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]
    return r.stderr


def test_mini_bag_is_fine(tmp_path):
    bag = _mini_bag(tmp_path / "ok.bag")
    r = _inspect("-q", "ingest", bag, "-o", tmp_path / "s", "--rig", TRUTH_RIG, *MINI, "--json")
    s = json.loads(r.stdout)
    assert s["frames"] == 5 and s["scans"] == 5 and s["dropped"] == {}


def test_a_stream_without_header_stamps_uses_receive_times(tmp_path):
    bag = _mini_bag(tmp_path / "u.bag", unstamped=True)
    r = _inspect("-q", "ingest", bag, "-o", tmp_path / "s", "--rig", TRUTH_RIG, *MINI, "--json")
    s = json.loads(r.stdout)
    assert any("topic /j: messages carry no header stamp" in w for w in s["warnings"])
    # The readings arrive 2 ms after the frames' stamps: the first frame precedes every reading.
    assert s["frames"] == 4 and s["dropped"] == {
        "frames with a joint-reading gap": 1,
        "scans with a joint-reading gap": 1,
    }


def test_bad_recordings(tmp_path):
    (tmp_path / "text.bag").write_text("hello\n")
    _fails(tmp_path, tmp_path / "text.bag", *MINI, match="text.bag: not a readable ROS bag")
    (tmp_path / "junk.mcap").write_bytes(b"\x00" * 100)
    _fails(tmp_path, tmp_path / "junk.mcap", *MINI, match="junk.mcap: not a readable ROS bag")
    (tmp_path / "folder").mkdir()
    _fails(tmp_path, tmp_path / "folder", *MINI, match="folder: not a readable ROS bag")
    _fails(tmp_path, tmp_path / "absent.bag", *MINI, match="recording not found: ")
    good = _mini_bag(tmp_path / "good.bag")
    _fails(tmp_path, [good, tmp_path / "folder"], *MINI, match="cannot be read as one recording")
    raw = good.read_bytes()
    (tmp_path / "cut.bag").write_bytes(raw[: len(raw) // 2])
    _fails(
        tmp_path,
        tmp_path / "cut.bag",
        *MINI,
        match="cut.bag: not a readable ROS bag or MCAP file, or truncated",
    )
    m = _mini_bag(tmp_path / "m", fmt="mcap")
    f = next(m.glob("*.mcap"))
    raw = f.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(raw[: len(raw) * 2 // 3])
    _fails(
        tmp_path,
        tmp_path / "cut.mcap",
        *MINI,
        match="cut.mcap: not a readable ROS bag or MCAP file, or truncated",
    )
    # Damage inside the data (the index intact): found while reading, named by message.
    bad = bytearray(raw)
    for k in range(len(bad) // 4, len(bad) // 2, 97):
        bad[k] ^= 0x5A
    (tmp_path / "damaged.mcap").write_bytes(bytes(bad))
    # (Where the damage lands decides which check finds it: the reader, or a decoder naming its topic.)
    err = _fails(tmp_path, tmp_path / "damaged.mcap", *MINI, match="error: ")
    assert "damaged.mcap: cannot read the recording at message" in err or "error: topic /" in err


def test_bad_topics(tmp_path):
    bag = _mini_bag(tmp_path / "b.bag")
    _fails(
        tmp_path,
        bag,
        *MINI,
        "--image",
        "left=/nope",
        match="no topic /nope (image left); topics are: /j, /l, /pts, /r",
    )
    two = ["--image", "left=/l", "--image", "right=/r"]
    want = "topic /pts (joints) is sensor_msgs/msg/PointCloud2, expected sensor_msgs/msg/JointState"
    _fails(tmp_path, bag, *two, "--joints", "/pts", match=want)
    _fails(tmp_path, bag, *MINI, "--joints", "/l", match="topic /l is mapped twice (image left and joints)")
    _fails(
        tmp_path,
        bag,
        *MINI,
        "--joint",
        "bucket=tip",
        match="topic /j: JointState has no joint tip (it has: swing, boom, stick, bucket)",
    )
    _fails(tmp_path, bag, *MINI, "--lidar", "lidar_roof=/pts", match="lidars: lidar_roof not in rig")
    _fails(tmp_path, bag, *MINI, "--start", "100", match="topic /l: no message between 100 s and the end")
    _fails(
        tmp_path,
        bag,
        *MINI,
        "--start",
        "0.5",
        "--end",
        "0.1",
        match="time.end_s (0.1) must be after time.start_s (0.5)",
    )
    _fails(tmp_path, bag, "--image", "left=/l", match="images: give the rig's stereo pair left and right")


def test_bad_messages(tmp_path):
    sizes = [(320, 180)] * 3 + [(160, 90)] * 2
    _fails(
        tmp_path,
        _mini_bag(tmp_path / "v.bag", sizes=sizes),
        *MINI,
        match="topic /l: images of varying size (160x90 at message 4, 320x180 before)",
    )
    _fails(
        tmp_path,
        _mini_bag(tmp_path / "s.bag", sizes=[(160, 90)] * 5),
        *MINI,
        match="topic /l: images are 160x90 but the rig's camera left is 320x180",
    )
    _fails(
        tmp_path,
        _mini_bag(tmp_path / "c.bag", cloud_fields=("x", "y", "intensity")),
        *MINI,
        match="topic /pts: PointCloud2 has no z field (fields: x, y, intensity)",
    )
    back = [0.0, 0.1, 0.2, 0.15, 0.4]
    _fails(
        tmp_path,
        _mini_bag(tmp_path / "t.bag", joint_t=back),
        *MINI,
        match="topic /j: header stamps go backwards or repeat at message 4",
    )
    _fails(
        tmp_path,
        _mini_bag(tmp_path / "n.bag", joint_names=["a", "b"]),
        *MINI,
        match="topic /j: JointState has no joint swing, boom, stick, bucket (it has: a, b)",
    )


@pytest.mark.slow
def test_round_trip_of_a_site_in_a_crs_keeps_its_gnss_placement(tiny_geo_survey, tmp_path):
    """A georeferenced site (gnss.csv, T_cabin_gnss in the rig) exported and ingested is surveyed in the same
    site coordinates with the same GNSS placement: NavSatFix and heading through geographic and back.

    The site is conftest's tiny_geo_site (seed 2, EPSG:3006 at 674000,6580000,30,37, every placement error
    on), read only; its session survey (prior and survey with the true rig) is the original's."""
    site = tiny_geo_survey.site
    rig = site / "truth" / "rig.yaml"
    _inspect("-q", "export-bag", site, "-o", tmp_path / "bag.mcap", "--config-out", tmp_path / "cfg.yaml")
    _inspect(
        "-q",
        "ingest",
        tmp_path / "bag.mcap",
        "-o",
        tmp_path / "in",
        "--rig",
        rig,
        "--config",
        tmp_path / "cfg.yaml",
    )
    meta = yaml.safe_load((tmp_path / "in" / "site.yaml").read_text())
    assert meta["crs"] == "EPSG:3006" and "T_site_vehicle" not in meta  # the survey places it from gnss.csv
    w = tmp_path / "ingested"
    _inspect("-q", "prior", tmp_path / "in", "--rig", rig, "-o", w / "prior.tif")
    _inspect("-q", "survey", tmp_path / "in", "--rig", rig, "--prior", w / "prior.tif", "-o", w / "survey")
    a = json.loads((tiny_geo_survey.result.out_dir / "survey.json").read_text())["placement"]
    b = json.loads((w / "survey" / "survey.json").read_text())["placement"]
    assert a["source"] == b["source"] == "gnss" and a["fixes_used"] == b["fixes_used"]
    # gnss.csv holds 0.1 mm and 1e-6 deg; through latitude/longitude and back the fit moves far less than that.
    np.testing.assert_allclose(b["origin"], a["origin"], rtol=0, atol=2e-4)
    assert abs(b["azimuth_deg"] - a["azimuth_deg"]) < 1e-5
