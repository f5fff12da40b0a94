"""C2C on the real OpenCV/Bouguet stereo sample and CLI behaviour."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from inspect_cli.calibrate import c2c, stereo_capture
from inspect_cli.calibrate.board import board_from_spec, load_board
from inspect_cli.cli.main import app
from inspect_cli.rig import load_rig

REPO = Path(__file__).resolve().parents[1]
# Bouguet's published stereo result (README of the sample): T in mm, right camera w.r.t. left.
BOUGUET_T_MM = np.array([-99.80198, 1.12443, 0.05041])
BOUGUET_FC = {"left": (533.00371, 533.15260), "right": (536.98262, 536.56938)}


@pytest.fixture(scope="module")
def sample(shared_data) -> Path:
    d = shared_data / "opencv-stereo-chessboard"
    if not d.is_dir():
        pytest.skip("opencv-stereo-chessboard sample absent")
    return d


@pytest.fixture(scope="module")
def real_result(sample, tmp_path_factory):
    """One c2c run through the CLI (13 pairs, ~10 s): its JSON, rig.yaml and report."""
    out = tmp_path_factory.mktemp("c2c")
    args = [
        "-q",
        "calibrate",
        "c2c",
        str(sample),
        "--board",
        "9x6",
        "--square",
        "0.03",
        "-o",
        str(out / "rig.yaml"),
        "--report",
        str(out / "report"),
        "--json",
    ]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout), out


@pytest.mark.slow
def test_real_sample_matches_bouguet(real_result):
    d, _ = real_result
    baseline = d["stereo"]["baseline_m"]
    ref = np.linalg.norm(BOUGUET_T_MM) / 1000
    assert abs(baseline - ref) / ref < 0.005
    for cam in d["cameras"]:
        fu, fv = BOUGUET_FC[cam["name"]]
        assert abs(cam["intrinsics"][0] - fu) / fu < 0.01
        assert abs(cam["intrinsics"][1] - fv) / fv < 0.01
        assert cam["rms_px"] < 0.3  # SB detector; the classic one gives ~0.41-0.46 px on this sample
    # Direction of the baseline too: the right camera is ~100 mm along the left camera's +x, so T is -x.
    t = np.array(d["stereo"]["T_right_left"])[:3, 3]
    assert (
        np.degrees(np.arccos(np.dot(t, BOUGUET_T_MM) / np.linalg.norm(t) / np.linalg.norm(BOUGUET_T_MM)))
        < 1.0
    )
    assert d["stereo"]["rms_px"] < 0.35
    assert d["stereo"]["views"] >= 12
    assert [c["name"] for c in d["cameras"]] == ["left", "right"] and len(d["cameras"][0]["intrinsics"]) == 4


@pytest.mark.slow
def test_real_sample_writes_rig_and_report(real_result):
    _, out = real_result
    rig = load_rig(out / "rig.yaml")
    assert rig.boom_joint.source == "unknown"
    assert rig.transforms["T_right_left"].source == "c2c"
    assert rig.transforms["T_right_left"].covariance is not None
    rep = json.loads((out / "report" / "c2c.json").read_text())
    assert {"cameras", "stereo", "views"} <= set(rep)
    assert (out / "report" / "c2c_views.png").stat().st_size > 1000
    assert (out / "report" / "c2c_coverage.png").stat().st_size > 1000
    # Intrinsic standard deviations come from calibrateCameraExtended and are sub-pixel here.
    assert all(0 < s < 2.0 for s in rig.cameras["left"].extra["calibration"]["intrinsics_std"])


def test_pairing_left_right_folders(tmp_path):
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for k in ("000", "001"):
            (tmp_path / side / f"{k}.png").write_bytes(b"")
    (tmp_path / "right" / "002.png").write_bytes(b"")
    left, right = stereo_capture.find_image_pairs(tmp_path)
    assert sorted(left) == ["000.png", "001.png"]
    assert sorted(right) == ["000.png", "001.png", "002.png"]


def test_board_spec():
    b = board_from_spec("9x6", 0.03)
    assert b.object_points().shape == (54, 3)
    assert np.allclose(b.object_points()[8], [0.24, 0, 0])
    assert b.orientable


def test_cli_help():
    r = CliRunner().invoke(app, ["calibrate", "c2c", "--help"])
    assert r.exit_code == 0
    assert "--board" in r.output


def test_cli_bad_board(sample, tmp_path):
    # A few images are enough to show the message; link them so the test stays fast.
    for f in ("left01.jpg", "right01.jpg", "left02.jpg", "right02.jpg"):
        (tmp_path / f).symlink_to(sample / f)
    r = CliRunner().invoke(
        app,
        [
            "calibrate",
            "c2c",
            str(tmp_path),
            "--board",
            "7x7",
            "--square",
            "0.03",
            "-o",
            str(tmp_path / "rig.yaml"),
        ],
    )
    assert r.exit_code == 1
    assert "was not found in any" in r.output and "--board" in r.output
    assert not (tmp_path / "rig.yaml").exists()


def test_cli_missing_square(tmp_path):
    r = CliRunner().invoke(app, ["calibrate", "c2c", str(tmp_path), "--board", "9x6"])
    assert r.exit_code == 1
    assert "--square" in r.output


@pytest.mark.slow
def test_real_sample_fisheye_model(sample, tmp_path):
    board = load_board(REPO / "calib" / "board-9x6-30mm.yaml")
    sub = tmp_path / "sub"
    sub.mkdir()
    for k in ("01", "02", "03", "04", "05", "06", "11", "12"):
        for side in ("left", "right"):
            (sub / f"{side}{k}.jpg").symlink_to(sample / f"{side}{k}.jpg")
    r = c2c.run(sub, board, config=c2c.C2CConfig(model="equidistant"))
    assert (
        r.cameras["left"].distortion_model == "equidistant" and len(r.cameras["left"].distortion_coeffs) == 4
    )
    # The lens is not a fisheye, but the equidistant model fits it about as well (measured 0.26 px, 99.43 mm).
    assert r.cameras["left"].rms_px < 0.35
    assert abs(np.linalg.norm(r.T_right_left.matrix[:3, 3]) - 0.0998) / 0.0998 < 0.01


def test_wrong_board_size_is_an_error_not_a_calibration(tiny_site, tmp_path):
    """A 3x3 board definition still finds corner grids in a 7x4 board's images; the RMS gives it away."""
    from typer.testing import CliRunner

    from inspect_cli.cli.main import app

    out = tmp_path / "rig.yaml"
    r = CliRunner().invoke(
        app,
        [
            "calibrate",
            "c2c",
            str(tiny_site / "calibration" / "stereo"),
            "--board",
            "3x3",
            "--square",
            "0.1",
            "-o",
            str(out),
        ],
    )
    assert r.exit_code == 1 and "--board" in r.output and "Traceback" not in r.output
    assert not out.exists()
