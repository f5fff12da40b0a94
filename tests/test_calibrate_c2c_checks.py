"""C2C's checks on simulated captures: an outlier view is reported and left out; narrow coverage and tilt warn."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from inspect_cli.calibrate import c2c
from inspect_cli.calibrate.board import load_board
from inspect_cli.kinematics import Joints, T_vehicle_sensor
from inspect_cli.simulate import rigs
from inspect_cli.simulate.captures import CALIBRATION_BOOM_DEG, SIM_BOARDS, BoardRenderer, board_facing
from inspect_cli.simulate.config import config_for, sensor_rig


def _wave(img: np.ndarray, amp_px: float, period_px: float) -> np.ndarray:
    """The image with a smooth sideways wave: the board is still found, but no lens model fits its corners."""
    h, w = img.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    mx = xx + amp_px * np.sin(2 * np.pi * yy / period_px)
    my = yy + amp_px * np.cos(2 * np.pi * xx / period_px)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@pytest.mark.slow
def test_outlier_view_reported_and_left_out(tiny_site, tmp_path):
    """One left image warped by a 1.5 px wave of 60 px period (corners still found, moved ~1.4 px in a
    pattern no pose or lens fits, against ~0.05 px RMS for the clean views): c2c must name it, leave it out
    of that camera and of the stereo pairs, and come out as good as without it. (A 2.5 px wave of 40 px
    lost the board in some views.)"""
    src = tiny_site / "calibration" / "stereo"
    cap = tmp_path / "stereo"
    shutil.copytree(src, cap)
    name = sorted(p.name for p in (cap / "left").glob("*.png"))[3]
    img = cv2.imread(str(cap / "left" / name), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(cap / "left" / name), _wave(img, 1.5, 60.0))
    board = load_board(tiny_site / "calibration" / "board.yaml")
    clean = c2c.run(src, board)
    r = c2c.run(cap, board)
    stem = Path(name).stem
    assert any("outlier" in w and stem in w and "'left'" in w for w in r.warnings), r.warnings
    v = {(x.camera, x.name): x for x in r.views}
    bad = next(x for (cam, n), x in v.items() if cam == "left" and stem in n)
    assert not bad.used and bad.rms_px > 0.3
    assert all(x.used for x in r.views if x is not bad)
    assert any(stem in d for d in r.summary()["dropped_views"])
    # Left out of the stereo solve too: one pair fewer than the clean run, and the same quality.
    assert r.summary()["stereo"]["views"] == clean.summary()["stereo"]["views"] - 1
    assert r.stereo_rms_px < 1.5 * clean.stereo_rms_px
    assert r.cameras["left"].rms_px < 1.5 * clean.cameras["left"].rms_px
    assert not any("outlier" in w for w in clean.warnings)
    # The simulator's capture (board over a 4x4 grid of image positions, tilts 10-45 deg) warns about neither.
    assert not any("no board corners" in w or "tilt spans only" in w for w in clean.warnings), clean.warnings


def _centred_capture(root: Path, n: int, tilt_deg: tuple[float, float]) -> None:
    """Stereo pairs with the board always in the middle of the left image, at 1.6-2.0 m, tilted within ``tilt_deg``."""
    cfg = config_for("flat", "tiny", 0)
    rig = sensor_rig(rigs.true_rig(np.random.default_rng(3)), cfg)
    board = SIM_BOARDS["tiny"]
    z = np.zeros(1)
    j = Joints(z, np.radians([CALIBRATION_BOOM_DEG]), z, z)
    rng = np.random.default_rng(5)
    for side in ("left", "right"):
        (root / side).mkdir(parents=True)
    for k in range(n):
        T_wl = T_vehicle_sensor(rig, j, "left")[0]
        target = np.array([rng.normal(0, 0.02), rng.normal(0, 0.02), 1.0]) * rng.uniform(1.6, 2.0)
        T_wb = board_facing(
            T_wl, target, board, rng.uniform(*tilt_deg), rng.uniform(0, 360), rng.uniform(-10, 10)
        )
        for side in ("left", "right"):
            img = BoardRenderer(rig.camera(side), board).render(
                T_vehicle_sensor(rig, j, side)[0], T_wb, rng, 2.0
            )
            cv2.imwrite(str(root / side / f"{k:06d}.png"), img)


@pytest.mark.slow
def test_centred_views_warn_about_coverage_and_tilt(tmp_path):
    """Eight pairs, the board always centred and tilted 20-30 deg: no corners reach the image corners and
    the tilt spans < 20 deg, so both warnings must fire (the calibration itself still runs)."""
    _centred_capture(tmp_path / "st", 8, (20.0, 30.0))
    r = c2c.run(tmp_path / "st", SIM_BOARDS["tiny"])
    for side in ("left", "right"):
        cov = [w for w in r.warnings if f"camera '{side}'" in w and "no board corners" in w]
        assert cov and "top-left" in cov[0] and "bottom-right" in cov[0], r.warnings
        assert any(f"camera '{side}'" in w and "tilt spans only" in w for w in r.warnings), r.warnings
