"""Baseline: single-view stereo (Table II's second row): one rectified stereo pair matched densely
(StereoSGBM), placed by its joint readings alone; no sweep and no bundle adjustment."""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from ..camera import StereoRectification, stereo_rectify
from ..errors import DegenerateCaptureError, ParameterError
from ..jsonutil import to_jsonable
from ..rig import Rig
from .clock import SurveyClock
from .config import SurveyResult
from .control_points import placed_cloud
from .inputs import SurveyInputs, rig_placement_note
from .mount_check.checks import check_pair
from .outputs import SurveyOutputs, write_survey

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Disparity:
    """A stereo pair's dense disparity, in its rectified left image."""

    disparity_px: np.ndarray
    """(H, W) float32 disparity (SGBM's fixed point divided out; <= 0 where unmatched)."""
    rect: StereoRectification
    """The rectification it was computed in."""
    focal_px: float
    """Focal length of the rectified images."""
    baseline_m: float
    """Length of the stereo baseline."""


def run_single_view(inputs: SurveyInputs, out_dir: Path, force: bool, clock: SurveyClock) -> SurveyResult:
    """Survey from one stereo pair: ``match_pair``, ``disparity_points``, the DEM; writes ``out_dir``.

    The pair is frame ``config.single_view_frame`` (default: the middle of the sweep). It is placed
    by its joint readings alone, so its absolute error includes the full swing encoder error of that
    one frame. Timed as the multi-view survey's stages: ``tracking`` the matching, ``dense`` the
    points.
    """
    sweep, config, roi = inputs.sweep, inputs.config, inputs.roi
    with clock.stage("tracking"):
        k = config.single_view_frame if config.single_view_frame is not None else len(sweep) // 2
        if not 0 <= k < len(sweep):
            raise ParameterError(f"single-view frame {k} is not in 0..{len(sweep) - 1}")
        pair = sweep.pair(k)
        disparity = match_pair(*pair, inputs.rig)
    clock.record("bundle_adjustment", 0.0)
    with clock.stage("dense"):
        pts, sz = disparity_points(disparity, inputs.T_vehicle_left[k], roi)
    if len(pts) < 10:
        raise DegenerateCaptureError(
            f"{sweep.left[k]}: stereo matching found only {len(pts)} points in the ROI"
        )
    with clock.stage("dem"):
        cloud, budget = placed_cloud(inputs, pts, sz, inputs.T_vehicle_left, np.array([k]))
        mount = check_pair(inputs, k, pair, pts, sz)
    for line in mount.warnings():
        log.warning(line)
    dem = cloud.dem
    area = float(np.isfinite(dem.elevation).sum() * config.cell_m**2)
    summary = {
        "method": "single-view",
        "ba": None,
        "frame": int(k),
        "frames": len(sweep),
        "frames_used": 1,
        "blurred_frames": [],
        "features": 0,
        "tracks": 0,
        "points": int(len(pts)),
        "residual_rms_px": {},
        "area_m2": area,
        "cells": int(np.isfinite(dem.elevation).sum()),
        "cell_m": config.cell_m,
        "roi": list(roi),
        **cloud.frame,
        **budget,
        "inputs": inputs.record,
        "placement_note": rig_placement_note(inputs.rig),
        "config": to_jsonable(asdict(config)),
        "mount_check": to_jsonable(mount.to_dict()),
    }
    for k, v in (inputs.summary_extra or {}).items():
        summary[k] = {**summary[k], **v} if isinstance(v, dict) and isinstance(summary.get(k), dict) else v
    T_out = inputs.T_vehicle_left.copy()
    source = ["readings"] * len(sweep)
    outputs = SurveyOutputs(
        cloud.points, cloud.sigma_z, dem, cloud.T_left, source, summary, cloud.frame["crs"]
    )
    write_survey(out_dir, outputs, clock, force)
    return SurveyResult(out_dir, T_out, pts, dem, summary)


def match_pair(img_l: np.ndarray, img_r: np.ndarray, rig: Rig) -> Disparity:
    """The pair rectified (``camera.stereo_rectify``) and matched densely by StereoSGBM."""
    T_rl = rig.T("T_right_left")
    rect = stereo_rectify(rig.camera("left"), rig.camera("right"), T_rl)
    m1, m2 = rect.maps()
    rl = cv2.remap(img_l, m1[0], m1[1], cv2.INTER_LINEAR)
    rr = cv2.remap(img_r, m2[0], m2[1], cv2.INTER_LINEAR)
    f = float(rect.P1[0, 0])
    B = float(np.linalg.norm(T_rl[:3, 3]))
    # Disparities for ranges down to 2 m, in SGBM's multiples of 16.
    n_disp = int(16 * np.ceil(f * B / 2.0 / 16))
    block = 5
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=n_disp,
        blockSize=block,
        P1=8 * block * block,
        P2=32 * block * block,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=100,
        speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    return Disparity(sgbm.compute(rl, rr).astype(np.float32) / 16.0, rect, f, B)


def disparity_points(
    d: Disparity, T_vehicle_left: np.ndarray, roi: tuple[float, float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """The matched pixels as points in the vehicle frame, with the pair at ``T_vehicle_left``.

    Returns
    -------
    points (N, 3) inside ``roi`` (x and y), and their vertical 1-sigma (N,) from the depth's.
    """
    disp, f, B = d.disparity_px, d.focal_px, d.baseline_m
    xyz = cv2.reprojectImageTo3D(disp, d.rect.Q)
    ok = (disp > 0.5) & np.all(np.isfinite(xyz), axis=2)
    p_rect = xyz[ok].astype(np.float64)
    p_left = p_rect @ d.rect.R1  # R1 rotates the left camera into the rectified frame: p_rect = R1 p_left
    T = T_vehicle_left
    pts = p_left @ T[:3, :3].T + T[:3, 3]
    # Depth from disparity: sigma_z ~ Z^2 / (f B) * sigma_d, with sigma_d = 0.25 px for SGBM's subpixel fit.
    sz = p_rect[:, 2] ** 2 / (f * B) * 0.25
    keep = (pts[:, 0] >= roi[0]) & (pts[:, 0] <= roi[1]) & (pts[:, 1] >= roi[2]) & (pts[:, 1] <= roi[3])
    return pts[keep], sz[keep]
