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
    import rasterio

    _inspect("-q", "prior", site, "--rig", TRUTH_RIG, "-o", out / "prior.tif")
    _inspect("-q", "survey", site, "--rig", TRUTH_RIG, "--prior", out / "prior.tif", "-o", out / "survey")
    with rasterio.open(out / "survey" / "dem.tif") as ds:
        z = ds.read(ds.descriptions.index("elevation") + 1).astype(np.float64)
    poses = (out / "survey" / "poses.csv").read_text().splitlines()
    return {"json": json.loads((out / "survey" / "survey.json").read_text()), "z": z, "poses": poses}


@pytest.fixture(scope="module")
def original_survey(tmp_path_factory) -> dict:
    return _survey(TINY, tmp_path_factory.mktemp("orig"))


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
    assert (site / "survey" / "frames.csv").read_text() == (TINY / "survey" / "frames.csv").read_text()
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
