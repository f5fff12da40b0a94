"""`inspect survey`: the landscape from the swing-sweep stereo images (paper section VII).

Stages (each timed in ``survey.json`` ``timings_s``):

1. ``poses``: every frame's left-camera pose from the joint readings through the calibrated chain, with
   the sensor accuracies as their covariance (``ba.pose_prior_covariance``).
2. ``blur``: variance of the Laplacian of every left image; frames far below the sweep's median are
   motion-blurred, reported and dropped.
3. ``tracking``: FAST features in keyframes, tracked by the batched affine KLT (tracking.py) into the
   left and right images of the following frames, every guess predicted from the prior. While
   tracking, each new frame's pose is corrected on-line (pyramidal LK from the previous frame, then
   PnP on the keyframes' stereo points), because the swing encoder's 2 degrees would put the
   prediction tens of pixels off; those corrected poses only seed the tracker, the bundle adjustment
   starts from the joint readings.
4. ``bundle_adjustment``: ``ba.two_step`` (poses with the FAST tracks, then every point alone), or
   ``ba.full_ba`` with ``--ba full``.
5. ``dense``: a grid of patches in keyframes inside the region of interest, seeded by the refined poses
   and the prior, tracked the same way, triangulated and refined point by point (``ba.refine_points``).
6. ``dem`` and ``write``: inverse-variance weighted plane fit per DEM cell (``np.bincount`` sums), and
   every output written into ``OUT`` at once (``atomic_dir``).

Images are read frame by frame (a sliding window of keyframes is all that is held).
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from ..errors import DegenerateCaptureError, ParameterError
from ..geometry import invert
from ..io.dem import Dem, Grid, read_dem
from ..jsonutil import to_jsonable
from ..rig import Rig
from ..site import Site, load_site
from . import ba
from .clock import SurveyClock
from .config import BA_MODES, METHODS, SurveyConfig, SurveyResult
from .frames import select_frames, swing_travel_deg
from .gridding import grid_points
from .inputs import survey_inputs
from .outputs import SurveyOutputs, prefetch_imports, write_survey
from .parallel import track_sweep_parts
from .planning import dense_pass, klt_for, pose_pass
from .poses import align_chain, interpolate_poses, kinematic_poses
from .single_view import run_single_view
from .sweep import load_sweep
from .tracker import TrackingInputs, Tracks
from .types import BAProblem, Observations

# What the CLI, the pipeline and the benchmarks import from here; each lives in its own module.
__all__ = [
    "BA_MODES",
    "METHODS",
    "SurveyConfig",
    "SurveyResult",
    "kinematic_poses",
    "load_sweep",
    "run",
    "select_frames",
]

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------
# Inputs


# --------------------------------------------------------------------------------------------
# Tracking over the sweep


# --------------------------------------------------------------------------------------------
# Gridding and outputs


# --------------------------------------------------------------------------------------------
# The stage


def run(
    site: Site | str | Path,
    rig: Rig | str | Path,
    prior: Dem | str | Path,
    out_dir: str | Path,
    config: SurveyConfig = SurveyConfig(),
    force: bool = False,
) -> SurveyResult:
    """Survey a site: poses, tracking, bundle adjustment, dense cloud, DEM; writes ``out_dir``.

    Parameters
    ----------
    site : a ``Site`` or site folder (survey/frames.csv and images).
    rig : the calibrated rig (cameras, stereo extrinsic, kinematic chain), or its rig.yaml.
    prior : the LiDAR prior DEM (``inspect prior``) or its path; any DEM with an ``elevation`` band.
    out_dir : folder to write (created atomically; must not exist unless ``force``).

    Returns
    -------
    SurveyResult

    Raises
    ------
    InputDataError
        Missing/unreadable images, size mismatch, rig without cameras.
    DegenerateCaptureError
        Too few frames, or too little texture to track and triangulate.

    Notes
    -----
    The multi-view survey splits its work ``config.threads`` ways: decoding threads, and runs of
    keyframes of which all but the first go to forked worker processes (``config.processes``; the
    caller's process must be allowed to fork). OpenCV's own thread pool is held at one thread
    meanwhile (and restored after), as its workers inside each call would only compete with them for
    the same cores (measured on 2 cores, tracking of the standard sweep: 2.45-2.83 s with, 2.25-2.36 s
    without).
    """
    n_cv = cv2.getNumThreads()
    if config.method == "multi-view" and config.threads > 1:
        cv2.setNumThreads(1)
    try:
        return _run(site, rig, prior, out_dir, config, force)
    finally:
        cv2.setNumThreads(n_cv)


def _run(site, rig, prior, out_dir, config: SurveyConfig, force: bool) -> SurveyResult:
    from ..rig import load_rig

    clock = SurveyClock()
    config.validate()
    if not isinstance(rig, Rig):
        rig = load_rig(rig)
    out_dir = Path(out_dir)
    if out_dir.exists() and not force:
        raise ParameterError(f"output folder exists: {out_dir} (pass --force to replace it)")
    site = site if isinstance(site, Site) else load_site(site)
    prior_dem = prior if isinstance(prior, Dem) else read_dem(prior)
    with clock.stage("poses"):
        inputs = survey_inputs(site, rig, prior_dem, config)
    if config.method == "single-view":
        return run_single_view(inputs, out_dir, force, clock)
    sweep, surface, roi, T_kin, cov = (
        inputs.sweep,
        inputs.surface,
        inputs.roi,
        inputs.T_vehicle_left,
        inputs.pose_cov,
    )

    # The frames used, decoded once; blurred ones dropped.
    t0 = time.perf_counter()
    # One level below full resolution separates blurred from sharp frames best at both presets
    # (measured: blurred <= 0.46 x, sharp >= 0.75 x the median at 1280 px; 0.27 x vs 0.85 x at 320 px).
    level = klt_for(config.klt, rig.camera("left"), config.track_width_px).finest_level
    # laspy is needed by the last stage only: its import (0.06-0.14 s) runs beside the decoding
    prefetch = prefetch_imports()
    # Swing travel of every frame: the frame choice and the plans below space frames by it.
    travel = swing_travel_deg(sweep.readings_deg, sweep.timestamps_s)
    images, kept, blurred, examined = select_frames(sweep, level, config, travel)
    if blurred.size:
        log.warning("dropping %d motion-blurred frame(s): %s", blurred.size, blurred.tolist())
    if kept.size < 3:
        raise DegenerateCaptureError(
            f"{sweep.frames_csv}: only {kept.size} sharp frame(s) among the {examined} examined; a survey needs at least 3"
        )
    # Decoding and the blur check are one step: each replacement of a blurred frame is decoded on demand.
    clock.record("decode", time.perf_counter() - t0)
    prefetch.join()  # before any fork (``track_sweep_parts``): no import may be half done in a child

    L = rig.camera("left")
    # Sparse tracks for the pose step.
    t0 = time.perf_counter()
    tracking = TrackingInputs(sweep, images, rig, surface, roi, config)
    sp = track_sweep_parts(tracking, pose_pass(kept, travel[kept], T_kin, config, L))
    clock.record("tracking", time.perf_counter() - t0)
    n_sparse = len(sp.points_prior)
    if n_sparse < 20 or len(sp.obs) < 60:
        raise DegenerateCaptureError(
            f"{sweep.frames_csv}: only {n_sparse} features could be tracked (too little texture or overlap to triangulate)"
        )
    # Blur that the Laplacian missed shows up as a collapse of the tracking success.
    med_succ = np.nanmedian(sp.frame_success)
    collapsed = np.flatnonzero(sp.frame_success < 0.3 * med_succ)
    tracked = np.flatnonzero(np.isfinite(sp.frame_success))
    log.info(
        "tracking success per used frame: %s",
        dict(zip(tracked.tolist(), np.round(sp.frame_success[tracked], 2).tolist(), strict=True)),
    )
    obs = sp.obs
    if collapsed.size:
        log.warning("dropping %d frame(s) where tracking collapsed: %s", collapsed.size, collapsed.tolist())
        obs = obs.subset(~np.isin(obs.frame, collapsed))
        kept = np.setdiff1d(kept, collapsed)
        if kept.size < 3:
            raise DegenerateCaptureError(
                f"{sweep.frames_csv}: tracking collapsed in all but {kept.size} frame(s); a survey needs at least 3"
            )
    # Three robust (IRLS) iterations before the gate, not the library's five: from the readings' poses
    # (21-34 px rms) three already settle which observations are inliers. Measured on the four
    # standard scenes and the robust site: the same errors to 0.003 cm, BA 0.31 -> 0.25 s.
    bacfg = ba.BAConfig(backend=config.ba_backend, seed=config.seed, robust_iterations=3)
    # Points start from the tracking poses, moved rigidly onto the joint readings' poses on average
    # (the readings fix the absolute placement; the tracked chain the relative one).
    T_al = align_chain(sp.T_track, T_kin, kept)
    X0, valid = ba.triangulate(L, rig.camera("right"), T_al, rig.T("T_right_left"), obs, n_sparse)
    counts = np.bincount(obs.point, minlength=n_sparse)
    X0[~valid] = sp.points_prior[~valid]
    problem = _on_used_frames(
        BAProblem(L, rig.camera("right"), rig.T("T_right_left"), T_kin, cov, X0, obs), kept
    )
    t0 = time.perf_counter()
    dense_timing = 0.0
    if config.ba == "two-step":
        sel = np.flatnonzero(valid & (counts >= 3))
        res = ba.two_step(problem, bacfg, pose_points=sel if sel.size <= bacfg.pose_points else None)
        T_ref, _ = _place(
            _all_frames(res.T_vehicle_left, kept, T_kin),
            np.zeros((0, 3)),
            kept,
            T_kin,
            cov,
            sweep.timestamps_s,
        )
        clock.record("bundle_adjustment", time.perf_counter() - t0)
        t0 = time.perf_counter()
        dense = _dense(tracking, kept, travel[kept], T_ref)
        dobs = dense.obs
        Xd0, dvalid = ba.triangulate(
            L, rig.camera("right"), T_ref, rig.T("T_right_left"), dobs, len(dense.points_prior)
        )
        Xd0[~dvalid] = np.nan
        Xd, covd, rms_d, inl_d = ba.refine_points(
            L, rig.camera("right"), T_ref, rig.T("T_right_left"), dobs, Xd0
        )
        dense_timing = time.perf_counter() - t0
        rms = dict(res.rms_px)
        rms["dense"] = rms_d
    else:
        t0d = time.perf_counter()
        dense = _dense(tracking, kept, travel[kept], T_al)
        dense_timing = time.perf_counter() - t0d
        dobs = dense.obs
        off = n_sparse
        allobs = Observations.concat([obs, dobs], [0, off])
        Xd0, dvalid = ba.triangulate(
            L, rig.camera("right"), T_al, rig.T("T_right_left"), dobs, len(dense.points_prior)
        )
        Xd0[~dvalid] = np.nan
        t0 = time.perf_counter()
        full = BAProblem(L, rig.camera("right"), rig.T("T_right_left"), T_kin, cov, np.r_[X0, Xd0], allobs)
        res = ba.full_ba(_on_used_frames(full, kept), bacfg)
        T_ref, Xd = _place(
            _all_frames(res.T_vehicle_left, kept, T_kin),
            res.points[off:],
            kept,
            T_kin,
            cov,
            sweep.timestamps_s,
        )
        clock.record("bundle_adjustment", time.perf_counter() - t0)
        # The placement is a rigid motion: the points' covariances turn with it.
        G = (T_ref[kept[0]] @ invert(res.T_vehicle_left[0]))[:3, :3]
        covd = G @ res.point_cov[off:] @ G.T
        inl_d = res.inlier[len(obs) :]
        rms = dict(res.rms_px)
        rms["dense"] = res.rms_px.get("points")
    clock.record("dense", dense_timing)

    # Dense points: enough inlier views, a sane covariance, inside the ROI.
    t0 = time.perf_counter()
    Pd = len(Xd)
    views = np.bincount(dobs.point[inl_d], minlength=Pd)
    sz = np.sqrt(np.abs(covd[:, 2, 2]))
    keep = (
        np.all(np.isfinite(Xd), axis=1)
        & (views >= config.min_views)
        & np.isfinite(sz)
        & (sz <= config.max_point_sigma_m)
    )
    keep &= (Xd[:, 0] >= roi[0]) & (Xd[:, 0] <= roi[1]) & (Xd[:, 1] >= roi[2]) & (Xd[:, 1] <= roi[3])
    # Gross outliers against the prior (a mismatch that survived every check) cannot be right.
    dz_prior = Xd[:, 2] - surface.height(Xd[:, 0], Xd[:, 1])
    keep &= np.abs(dz_prior) < 0.5
    pts, szk = Xd[keep], sz[keep]
    if len(pts) < 10:
        raise DegenerateCaptureError(
            f"{sweep.frames_csv}: only {len(pts)} dense points survived (too little texture or overlap)"
        )
    grid = Grid.covering(roi[0], roi[1], roi[2], roi[3], config.cell_m)
    dem = grid_points(pts, szk, grid)
    clock.record("dem", time.perf_counter() - t0)
    valid_cells = np.isfinite(dem.elevation)
    area = float(valid_cells.sum() * config.cell_m**2)
    # Frames not used (not chosen, blurred, collapsed): interpolated (by ``_place``).
    T_out = T_ref.copy()
    summary = {
        "method": "multi-view",
        "ba": config.ba,
        "ba_backend": res.backend,
        "frames": len(sweep),
        "frames_used": int(len(kept)),
        "frames_examined": int(examined),
        "blurred_frames": sorted(blurred.tolist() + collapsed.tolist()),
        "features": int(n_sparse),
        "tracks": int((np.bincount(obs.point, minlength=n_sparse) >= 2).sum()),
        "sparse_observations": int(len(obs)),
        "dense_tracks": int(Pd),
        "dense_observations": int(len(dobs)),
        "points": int(len(pts)),
        "residual_rms_px": rms,
        "area_m2": area,
        "cells": int(valid_cells.sum()),
        "cell_m": config.cell_m,
        "roi": list(roi),
        "patch_tracks": int(sp.attempts + dense.attempts),
        "config": to_jsonable(asdict(config)),
    }
    source = np.full(len(sweep), "interpolated", object)
    source[kept] = "refined"
    wall = write_survey(out_dir, SurveyOutputs(pts, szk, dem, T_out, source.tolist(), summary), clock, force)
    log.info(
        "survey: %d points, %.1f m2 in %.1f s (%.3f s/m2)",
        len(pts),
        area,
        wall,
        summary["s_per_m2"] or np.nan,
    )
    return SurveyResult(out_dir, T_out, pts, dem, summary)


def _dense(tracking, kept, travel_deg, T) -> Tracks:
    i = tracking
    return track_sweep_parts(
        i, dense_pass(kept, travel_deg, T, i.surface, i.roi, i.config, i.rig.camera("left"))
    )


def _on_used_frames(problem: BAProblem, used: np.ndarray) -> BAProblem:
    """The BA problem over the used frames only (frame ``used[i]`` becomes frame ``i``).

    The others have no observation, only their readings' prior, which holds them where they are:
    their poses come out as they went in, and the step's cost does not, since the reduced camera
    system is 6F x 6F over every frame of the sweep (140 where 13 are used)."""
    idx = np.full(len(problem.T_vehicle_left_init), -1, np.int64)
    idx[used] = np.arange(len(used))
    o = problem.obs
    if (idx[o.frame] < 0).any():
        raise ValueError(
            "observations on frames outside the used ones (a bug: they would map to another frame)"
        )
    return BAProblem(
        problem.left,
        problem.right,
        problem.T_right_left,
        problem.T_vehicle_left_init[used],
        problem.pose_prior_cov[used],
        problem.points_init,
        Observations(o.point, idx[o.frame], o.camera, o.uv_px, o.sigma_px),
    )


def _all_frames(T_used: np.ndarray, used: np.ndarray, T_kin: np.ndarray) -> np.ndarray:
    """Poses of every frame: the used ones' refined, the others' still at their readings (``_place``
    interpolates those)."""
    T = T_kin.copy()
    T[used] = T_used
    return T


def _place(
    T: np.ndarray, X: np.ndarray, used: np.ndarray, T_kin: np.ndarray, cov: np.ndarray, t_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The sweep moved rigidly to where every frame's joint readings put it, the unused frames included.

    The bundle adjustment sees only the frames used (a third of the sweep): the others keep their
    readings' poses, and its gauge step (``ba.settle_gauge``) lets those pull the whole sweep back
    towards the readings of the used frames alone. But every frame's reading says where the sweep
    is (2 deg each, so 140 of them fix the yaw to 0.17 deg, the used 13 to 0.55): with the unused
    frames' poses interpolated from the refined ones, their readings count too.
    """
    return ba.settle_gauge(interpolate_poses(T, used, t_s), X, T_kin, cov)


# --------------------------------------------------------------------------------------------
# Baseline: single-view stereo (Table II's second row)
