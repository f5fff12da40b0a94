"""The survey pipeline end to end on a tiny simulated site, its outputs, evaluate, bad input and the CLI."""

from __future__ import annotations

import csv
import json
import os
import shutil

import cv2
import numpy as np
import pytest
from sim_truth import truth_poses
from typer.testing import CliRunner

from inspect_cli.errors import DegenerateCaptureError, InputDataError, InspectError
from inspect_cli.geometry import pose_error
from inspect_cli.io.dem import Dem, Grid, read_dem, write_dem
from inspect_cli.rig import load_rig
from inspect_cli.site import load_site
from inspect_cli.survey import evaluate as ev
from inspect_cli.survey import klt as tk
from inspect_cli.survey import run as sr
from inspect_cli.survey.adjustment import on_used_frames, place_sweep
from inspect_cli.survey.config import SurveyConfig
from inspect_cli.survey.frames import select_frames, swing_travel_deg
from inspect_cli.survey.gridding import grid_points
from inspect_cli.survey.parallel import can_fork, forked, merge_tracks
from inspect_cli.survey.planning import assign_cells, dense_plan, pose_plan
from inspect_cli.survey.poses import interpolate_poses, kinematic_poses
from inspect_cli.survey.sweep import load_sweep
from inspect_cli.survey.tracker import Tracks

FAST = SurveyConfig()
"""Tiny-site settings: the defaults (one dense patch per 5 cm cell keeps the tests to seconds)."""


# tiny_prior and tiny_survey (the tiny site's LiDAR prior and its survey with FAST, the defaults) are session
# fixtures in conftest.py: test_pipeline compares `inspect run` with them.


def test_survey_mount_check_quiet_with_the_right_rig(tiny_survey):
    """The mount check (issue 18, tests/test_mount_check.py) on the true rig: every reference ran,
    nothing beyond the stated sensor errors, no warning."""
    mount = tiny_survey.summary["mount_check"]
    assert mount["ok"] and mount["warnings"] == []
    assert {e["reference"] for e in mount["estimates"]} == {"poses", "prior", "stereo"}
    assert mount["unseen"] == ["yaw_deg"]


# ---------------------------------------------------------------------------------------- units


def test_grid_points_fits_planes_in_cells():
    """On a tilted plane the per-cell plane fit gives the elevation at the cell centre, not the mean of the points."""
    rng = np.random.default_rng(0)
    g = Grid(0.0, 0.0, 0.05, 20, 20)
    xy = rng.uniform(0.0, 1.0, (20000, 2)) ** 2  # deliberately uneven spread within cells
    z = 0.9 * xy[:, 0] + 0.3 * xy[:, 1] + 2.0
    dem = grid_points(np.column_stack([xy, z]), np.full(len(z), 0.01), g)
    X, Y = g.centers()
    ok = dem.bands["count"] >= 3
    assert ok.mean() > 0.5
    assert np.allclose(dem.elevation[ok], (0.9 * X + 0.3 * Y + 2.0)[ok], atol=1e-6)


def test_grid_points_one_point_per_cell_gives_the_centre():
    """One point per cell, anywhere in it: the neighbourhood plane puts each cell at its centre's height."""
    rng = np.random.default_rng(1)
    g = Grid(0.0, 0.0, 0.05, 30, 20)
    X, Y = g.centers()
    xy = np.column_stack([X.ravel(), Y.ravel()]) + rng.uniform(-0.025, 0.025, (X.size, 2))
    z = (
        1.0 * xy[:, 0] - 0.4 * xy[:, 1] + 0.5
    )  # a 45 degree slope: 2.5 cm off the centre is 2.5 cm off in height
    dem = grid_points(np.column_stack([xy, z]), np.full(len(z), 0.003), g)
    assert np.isfinite(dem.elevation).all() and (dem.bands["count"] == 1).all()
    assert np.allclose(dem.elevation, 1.0 * X - 0.4 * Y + 0.5, atol=1e-9)
    # The mean of the cell's own point (the old gridding) would be off by up to 1.75 cm.
    assert np.abs(z - (1.0 * X - 0.4 * Y + 0.5).ravel()).max() > 0.01


def test_grid_points_keeps_a_step_sharp():
    """A 10 cm bench riser through a 30 % slope, one point per cell: the cells beside the step fall back
    to their own point (off by at most slope x half a cell) instead of a plane smeared across it."""
    rng = np.random.default_rng(2)
    g = Grid(0.0, 0.0, 0.05, 40, 20)
    X, Y = g.centers()
    xy = np.column_stack([X.ravel(), Y.ravel()]) + rng.uniform(-0.025, 0.025, (X.size, 2))

    def f(x, y):
        return 0.3 * x + np.where(x > 1.0, 0.1, 0.0)

    dem = grid_points(np.column_stack([xy, f(xy[:, 0], xy[:, 1])]), np.full(X.size, 0.0007), g)
    err = np.abs(dem.elevation - f(X, Y))
    assert err.max() <= 0.3 * 0.025 * np.sqrt(2) + 1e-9
    # Away from the step the neighbourhood planes are exact.
    assert np.all(err[np.abs(X - 1.0) > 0.1] < 1e-9)


def test_interpolate_poses_follows_the_swing():
    """Frames left out are interpolated from their used neighbours: exact in rotation for a steady swing,
    the camera centre on the chord of the arc (extrapolated after the last used frame)."""
    from inspect_cli.geometry import make_T, rot_axis_angle

    t = np.arange(20) * 0.43
    ang = np.radians(1.0) * t / 0.43 - 0.2
    T0 = make_T(rot_axis_angle(np.array([1.0, 0, 0]), 2.0), np.array([4.0, 0.3, 2.8]))
    T = np.stack([make_T(rot_axis_angle(np.array([0, 0, 1.0]), a), np.zeros(3)) @ T0 for a in ang])
    used = np.arange(0, 20, 3)
    Ti = interpolate_poses(np.where(np.isin(np.arange(20), used)[:, None, None], T, np.eye(4)), used, t)
    err = np.array([pose_error(a, b) for a, b in zip(Ti, T, strict=True)])
    # A chord (or its extension past the last used frame, s > 1) is r theta^2 |s (s - 1)| / 2 off the arc.
    r, theta = np.linalg.norm(T0[:2, 3]), np.radians(3.0)
    i = np.clip(np.searchsorted(used, np.arange(20)) - 1, 0, len(used) - 2)
    s = (np.arange(20) - used[i]) / 3.0
    bound = r * theta**2 * np.abs(s * (s - 1)) / 2
    # (1e-5 deg: arccos's resolution near 1 in pose_error)
    assert err[:, 0].max() < 1e-5
    assert np.all(err[:, 1] <= 1.01 * bound + 1e-12)
    assert np.array_equal(Ti[used], T[used])


def test_place_counts_the_readings_of_unused_frames():
    """Placing a sweep of which only every third frame was refined: the same rigid placement as the
    priors of all frames give the true poses (what the readings allow), not that of the used third."""
    from ba_synthetic import make_problem

    from inspect_cli.survey import ba

    s = make_problem(frames=140, points=50, swing_range_deg=(-30.0, 30.0), seed=3)
    T0, cov = s.problem.T_vehicle_left_init, s.problem.pose_prior_cov
    t = np.arange(140) * 0.43
    used = np.arange(0, 140, 3)  # the survey's every-third frame
    T = T0.copy()  # as the BA leaves them: refined where used, the readings' pose elsewhere
    T[used] = s.T_true[used]
    best, _ = ba.settle_gauge(s.T_true, np.zeros((0, 3)), T0, cov)
    placed, _ = place_sweep(T, np.zeros((0, 3)), used, T0, cov, t)
    only_used, _ = ba.settle_gauge(T, np.zeros((0, 3)), T0, cov)
    err = np.array([pose_error(a, b) for a, b in zip(placed, best, strict=True)])
    bad = np.array([pose_error(a, b) for a, b in zip(only_used, best, strict=True)])
    # Over 1.3 deg the interpolated centres sit on chords, 0.3 mm inside the arc: the placement moves
    # by 0.0006 deg / 0.5 mm, against the 2 / sqrt(140) = 0.17 deg that 140 readings allow.
    assert err[:, 0].max() < 0.002 and err[:, 1].max() < 1.5e-3
    # Left at their readings, the unused frames' priors drag the sweep (5 deg here).
    assert bad[:, 0].max() > 10 * err[:, 0].max()


def test_se3_power_is_the_scaled_screw_motion():
    """The closed form against scipy's matrix functions, small rotations and negative powers included."""
    from scipy.linalg import expm, logm

    from inspect_cli.geometry import make_T, rot_axis_angle
    from inspect_cli.survey.poses import se3_power

    rng = np.random.default_rng(0)
    for ang in (0.4, 0.05, 1e-8):
        D = make_T(rot_axis_angle(rng.normal(size=3), ang), rng.normal(size=3))
        for s in (0.3, 1.7, 2.4, -0.6):
            ref = np.real(expm(s * logm(D)))
            assert np.abs(se3_power(D, s)[:3] - ref[:3]).max() < 1e-10


def test_plan_by_travel_windows_and_coarse_steps():
    """Pose windows reach the frames two marks on although each sits a little past its mark; at a
    coarse step a dense keyframe whose nearest frame is itself still gets its neighbours."""
    t = np.r_[0.0, 1.6, 6.2, 12.3, 18.1, 24.4, 30.2, 34.7, 36.3]  # end guards at 1.6 and 34.7
    kept = np.arange(len(t)) * 3
    refs, tg = pose_plan(kept, t, 6.0, 12.0)
    assert tg[int(kept[2])] == [int(kept[3]), int(kept[4])]  # 12.3 and 18.1 from 6.2: two frames
    assert all(len(v) >= 1 for r, v in tg.items() if r != kept[-1])
    refs, tg = dense_plan(kept, t, 8.0, (-8.0, -4.0, 4.0, 8.0))
    assert all(tg[int(r)] for r in refs)
    t20 = np.arange(0.0, 61.0, 20.0)
    refs, tg = dense_plan(np.arange(4), t20, 8.0, (-8.0, -4.0, 4.0, 8.0))
    assert tg[1] == [0, 2] and tg[2] == [1, 3]


def test_select_frames_drops_the_frames_under_the_local_median(tmp_path):
    """Every frame examined (frame step 0): select_frames drops exactly the frames whose blur score is
    under ``blur_ratio`` times scipy.ndimage.median_filter of the scores (15 frames, edges repeated),
    for thresholds between every two frames' ratios; at the default ratio those are the blurred frames,
    although the texture fades along the sweep so that a median of the whole sweep would drop sharp
    frames too. (Even windows included: 4 and 8 frames.)"""
    from scipy.ndimage import median_filter

    from inspect_cli.survey.frames import blur_score
    from inspect_cli.survey.sweep import Sweep

    rng = np.random.default_rng(2)
    for F, blurred_truth in ((4, [2]), (8, [3]), (23, [5, 12, 19])):
        paths = []
        for k, contrast in enumerate(np.linspace(0.5, 1.0, F)):
            tex = cv2.GaussianBlur(rng.normal(0.0, 1.0, (120, 160)).astype(np.float32), (0, 0), 1.2)
            img = 128 + 40 * contrast * tex / tex.std()
            if k in blurred_truth:  # motion blur: the fine texture gone
                img = cv2.GaussianBlur(img, (0, 0), 3.0)
            paths.append(tmp_path / f"{F}-{k}.png")
            cv2.imwrite(str(paths[-1]), np.clip(img, 0, 255).astype(np.uint8))
        sweep = Sweep(tmp_path / "frames.csv", np.zeros((F, 4)), 0.4 * np.arange(F), paths, paths)
        scores = np.array(
            [blur_score(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE).astype(np.float32), 1) for p in paths]
        )
        med = median_filter(scores, size=min(15, F), mode="nearest")
        r = np.unique(scores / med)
        for ratio in np.r_[0.5 * r[0], 0.5 * (r[1:] + r[:-1]), 2 * r[-1]]:
            cfg = SurveyConfig(frame_step_deg=0.0, blur_ratio=float(ratio), threads=1)
            images, kept, blurred, examined = select_frames(sweep, 0, cfg)
            want = np.flatnonzero(scores < ratio * med)
            assert blurred.tolist() == want.tolist()
            assert kept.tolist() == sorted(set(range(F)) - set(want.tolist())) == sorted(images.left)
            assert examined == F
        _, _, blurred, _ = select_frames(sweep, 0, SurveyConfig(frame_step_deg=0.0, threads=1))
        assert blurred.tolist() == blurred_truth
    # The faint start of the long sweep is under 0.6 x the whole sweep's median, but sharp.
    assert np.count_nonzero(scores < 0.6 * np.median(scores)) > len(blurred_truth)


def test_prior_surface_fills_holes_and_extends_its_edges():
    """Holes take their nearest valid cell (as scipy's exact EDT, up to ties); beyond the DEM's edge the
    surface keeps the edge cells' heights for two cells (slopes for one) and is NaN further out."""
    from scipy.ndimage import distance_transform_edt

    rng = np.random.default_rng(1)
    z = rng.normal(size=(40, 30))
    bad = rng.random(z.shape) < 0.3
    bad[10:25, 5:15] = True
    zz = np.where(bad, np.nan, z)
    g = Grid(0.0, 0.0, 0.1, 30, 40)
    s = tk.PriorSurface(Dem(g, {"elevation": zz}))
    inner = s.z[2:-2, 2:-2]
    assert np.array_equal(inner[~bad], z[~bad])
    d = distance_transform_edt(bad)
    src = {v: ij for ij, v in np.ndenumerate(z) if not bad[ij]}
    for ij in zip(*np.nonzero(bad), strict=True):
        si = src[inner[ij]]
        assert np.hypot(si[0] - ij[0], si[1] - ij[1]) == pytest.approx(d[ij])
    # a point 0.12 m beyond the left edge, level with cell row 0 (y = 3.95): the edge cell's height
    h = s.height(np.array([-0.12, -0.5]), np.array([3.95, 3.95]))
    assert h[0] == pytest.approx(inner[0, 0]) and np.isnan(h[1])
    # slopes (central differences over a cell either side) reach one cell less far
    gx, gy = s.gradient(np.array([-0.04, 0.05, -0.12]), np.array([3.85, 3.85, 3.85]))
    assert np.all(np.isfinite(gx[:2])) and np.all(np.isfinite(gy[:2])) and np.isnan(gx[2])


def test_on_used_frames_renumbers_and_refuses_strays():
    from ba_synthetic import make_problem

    p = make_problem(frames=12, points=30, swing_range_deg=(-10.0, 10.0), seed=1).problem
    used = np.unique(p.obs.frame)
    sub = on_used_frames(p, used)
    assert np.array_equal(used[sub.obs.frame], p.obs.frame) and len(sub.T_vehicle_left_init) == len(used)
    with pytest.raises(ValueError):
        on_used_frames(p, used[1:])


def test_merge_tracks_moves_the_later_chain_onto_the_earlier():
    """Two runs of keyframes (``track_sweep_parts``) share frames 4-5: the later run's chain, started
    from readings 2 deg off, is moved rigidly onto the earlier one there, point ids follow on."""
    from inspect_cli.geometry import make_T, rot_axis_angle
    from inspect_cli.survey.types import Observations

    F = 10
    T_true = np.stack(
        [
            make_T(rot_axis_angle(np.array([0, 0, 1.0]), np.radians(1.5 * k)), np.array([4.0, 0, 2.8]))
            for k in range(F)
        ]
    )
    off = make_T(rot_axis_angle(np.array([0, 0, 1.0]), np.radians(2.0)), np.array([0.01, -0.02, 0.0]))

    def tracks(frames, T, n_pts):
        o = Observations(
            np.arange(n_pts),
            np.full(n_pts, frames[0]),
            np.zeros(n_pts, np.int8),
            np.zeros((n_pts, 2)),
            np.ones(n_pts),
        )
        succ = np.full(F, np.nan)
        succ[frames] = 0.9
        return Tracks(o, np.zeros((n_pts, 3)), np.full(n_pts, frames[0]), T, n_pts, succ)

    a = tracks(np.arange(0, 6), T_true, 3)
    b = tracks(np.arange(4, 10), off @ T_true, 5)  # a whole chain 2 deg off: its start had only readings
    m = merge_tracks([(a, np.arange(0, 6)), (b, np.arange(4, 10))], np.tile(np.eye(4), (F, 1, 1)), True)
    rot, tr = pose_error(m.T_track, T_true)
    assert rot.max() < 1e-5 and tr.max() < 1e-9  # (1e-5 deg: arccos resolution in pose_error)
    assert m.obs.point.tolist() == [0, 1, 2, 3, 4, 5, 6, 7]
    assert len(m.points_prior) == 8 and m.attempts == 8
    assert np.allclose(m.frame_success, 0.9)


def _pose_keyframes(site):
    """The pose step's keyframes of the default survey of ``site`` (``pose_plan`` on the frames it uses)."""
    rig = load_rig(site / "truth" / "rig.yaml")
    sweep = load_sweep(load_site(site), rig)
    travel = swing_travel_deg(sweep.readings_deg, sweep.timestamps_s)
    _, kept, _, _ = select_frames(sweep, 0, FAST)
    refs, _ = pose_plan(kept, travel[kept], FAST.keyframe_deg, FAST.window_deg)
    return refs


def test_survey_in_two_runs_matches_one_chain(tiny_site_no_calibration, tiny_prior, tiny_survey, tmp_path):
    """The default survey tracks in two runs of keyframes (two threads); one thread gives one chain.
    Same DEM cells to well under the tiny preset's error, and the same error."""
    from dataclasses import replace

    refs = _pose_keyframes(tiny_site_no_calibration)
    assert len(refs) >= 8  # the default's pose step does run as two runs of >= 4 keyframes
    r1 = sr.run(
        tiny_site_no_calibration,
        tiny_site_no_calibration / "truth" / "rig.yaml",
        tiny_prior,
        tmp_path / "one",
        replace(FAST, threads=1),
    )
    a, b = tiny_survey.dem.elevation, r1.dem.elevation
    both = np.isfinite(a) & np.isfinite(b)
    assert both.sum() > 0.95 * np.isfinite(b).sum()
    truth = tiny_site_no_calibration / "truth" / "asbuilt.tif"
    e2, e1 = ev.evaluate(tiny_survey.out_dir, truth), ev.evaluate(r1.out_dir, truth)
    assert (
        abs(e2["aligned"]["median_abs_cm"] - e1["aligned"]["median_abs_cm"])
        < 0.1 * e1["aligned"]["median_abs_cm"] + 0.02
    )
    assert np.median(np.abs(a[both] - b[both])) * 100 < 0.5 * e1["aligned"]["median_abs_cm"]


def test_runs_in_processes_equal_runs_in_threads(tiny_site_no_calibration, tiny_prior, tiny_survey, tmp_path):
    """The later run of keyframes in a forked process (the default) or in a thread: the same numbers."""
    from dataclasses import replace

    if not can_fork():
        pytest.skip("this platform does not fork")
    assert FAST.processes and FAST.threads == 2
    refs = _pose_keyframes(tiny_site_no_calibration)
    assert len(refs) // 4 >= 2  # so the default survey did fork a second run
    r = sr.run(
        tiny_site_no_calibration,
        tiny_site_no_calibration / "truth" / "rig.yaml",
        tiny_prior,
        tmp_path / "thr",
        replace(FAST, processes=False),
    )
    assert np.array_equal(r.points, tiny_survey.points)
    assert np.array_equal(r.dem.elevation, tiny_survey.dem.elevation, equal_nan=True)
    assert np.array_equal(r.T_vehicle_left, tiny_survey.T_vehicle_left)


def test_forked_worker_returns_values_and_raises_errors():
    if not can_fork():
        pytest.skip("this platform does not fork")
    big = np.arange(10**6, dtype=np.float64)
    assert np.array_equal(forked(lambda: big * 2)(), big * 2)  # inherited, computed, sent back

    def fails():
        raise DegenerateCaptureError("frames.csv: nothing to track")

    with pytest.raises(DegenerateCaptureError, match="nothing to track"):
        forked(fails)()

    def dies():
        os._exit(3)

    with pytest.raises(InspectError, match="exit code 3"):
        forked(dies)()


def test_a_forked_worker_stuck_on_an_inherited_lock_is_replaced_by_the_parent(caplog):
    # A lock held by another thread at the fork stays held in the child for ever (seen as a survey worker
    # waiting at 0 % CPU under load): the parent stops it and does its work itself.
    import threading

    if not can_fork():
        pytest.skip("this platform does not fork")
    lock = threading.Lock()

    def needs_the_lock():
        with lock:
            return 42

    lock.acquire()
    child = forked(needs_the_lock, stall_s=1.0)
    lock.release()  # the parent's copy is free again; the child's stays taken
    assert child() == 42
    assert "s of CPU in" in caplog.text and not child.process.is_alive()

    # Stuck but not idle: a thread waiting on the inherited lock in 5 ms steps (as the main thread of a
    # child whose other thread holds the GIL while it waits in OpenCV asks for the GIL every 5 ms) uses
    # about 1 % of a core, which is not work.
    def polls_for_the_lock():
        while not lock.acquire(timeout=0.005):
            pass
        lock.release()
        return 43

    lock.acquire()
    child = forked(polls_for_the_lock, stall_s=2.0)
    lock.release()
    assert child() == 43 and not child.process.is_alive()
    assert caplog.text.count("s of CPU in") == 2

    from inspect_cli.survey.clock import cpu_s

    def spin():  # 0.3 s of CPU in the child
        import time

        t = time.process_time()
        while time.process_time() - t < 0.3:
            pass

    c0 = cpu_s()
    forked(spin)()
    assert cpu_s() - c0 >= 0.25  # survey.json's cpu_s counts the workers' CPU too


def test_assign_cells_gives_each_cell_its_most_central_keyframes():
    """Three cameras looking down from 3 m, 0.6 m apart: each cell centre is measured from its nearest
    keyframe(s), exactly ``per_cell`` times, at the pixel of its centre."""
    from inspect_cli.camera import Camera
    from inspect_cli.geometry import look_at

    cam = Camera("left", (300.0, 300.0, 160.0, 90.0), (320, 180))
    g = Grid(-3.0, -3.0, 0.1, 60, 60)
    surface = tk.PriorSurface(Dem(g, {"elevation": np.zeros(g.shape)}))
    xk = np.array([-0.6, 0.0, 0.6])
    T = np.stack(
        [look_at(np.array([x, 0.0, 3.0]), np.array([x, 0.0, 0.0]), np.array([0, 1.0, 0])) for x in xk]
    )
    # One row of cells along x at y = 0.05: the score's x term decides (no ties).
    roi = (-1.5, 1.5, 0.0, 0.1)
    cx = np.arange(-1.45, 1.5, 0.1)
    for per_cell in (1, 2):
        X, Y = Grid.covering(*roi, 0.1).centers()
        uv = assign_cells(cam, T, surface, np.c_[X.ravel(), Y.ravel()], per_cell, 5.0)
        for k, u in enumerate(uv):
            o, d = tk.rays_vehicle(cam, T[k], u)
            P = o - d * (o[:, 2:3] / d[:, 2:3])
            assert np.allclose(P[:, 1], 0.05, atol=1e-9)
            owners = np.argsort(np.abs(cx[:, None] - xk[None, :]), axis=1)[:, :per_cell]
            want = cx[(owners == k).any(axis=1)]
            assert np.allclose(np.sort(P[:, 0]), want, atol=1e-9)


def test_select_frames_spacing_and_short_sweeps(tiny_site_no_calibration):
    """A frame at every ``frame_step_deg`` of (smoothed) swing travel, the first and last always, and
    the end guards; a spacing longer than the sweep still leaves three frames; 0 keeps every frame."""
    from dataclasses import replace

    rig = load_rig(tiny_site_no_calibration / "truth" / "rig.yaml")
    sweep = load_sweep(load_site(tiny_site_no_calibration), rig)
    travel = swing_travel_deg(sweep.readings_deg, sweep.timestamps_s)
    F = len(sweep)
    # The readings are 2 deg noisy per frame; the smoothed travel is monotonic and spans the readings'
    # range to within the end readings' noise.
    sw = sweep.readings_deg[:, 0]
    assert np.all(np.diff(travel) > 0) and abs(travel[-1] - abs(sw[-1] - sw[0])) < 3 * 2.0
    per = float(np.median(np.diff(travel)))
    cfg = SurveyConfig(frame_step_deg=2.5 * per, end_guard_deg=0.0)
    _, kept, blurred, examined = select_frames(sweep, 0, cfg)
    assert not blurred.size and examined == len(kept)
    assert kept[0] == 0 and kept[-1] == F - 1
    gaps = np.diff(travel[kept])
    # Each chosen frame is the first at or past its mark: gaps within one frame's travel of the step.
    assert np.all(gaps[:-1] <= cfg.frame_step_deg + np.diff(travel).max() + 1e-9)
    assert np.all(gaps[:-1] >= cfg.frame_step_deg - np.diff(travel).max() - 1e-9)
    # The end guards add the first frames at or past ``end_guard_deg`` from either end.
    g = 0.5 * per
    _, kg, _, _ = select_frames(sweep, 0, replace(cfg, end_guard_deg=g))
    extra = sorted(set(kg.tolist()) - set(kept.tolist()))
    assert set(extra) <= {int(np.searchsorted(travel, g)), int(np.searchsorted(travel, travel[-1] - g))}
    assert int(np.searchsorted(travel, g)) in kg and int(np.searchsorted(travel, travel[-1] - g)) in kg
    _, kept, _, _ = select_frames(sweep, 0, SurveyConfig(frame_step_deg=1000.0, end_guard_deg=0.0))
    assert kept.tolist() == [0, (F - 1) // 2, F - 1] or kept.tolist() == [0, F // 2, F - 1]
    _, kept, _, _ = select_frames(sweep, 0, SurveyConfig(frame_step_deg=0.0))
    assert kept.tolist() == list(range(F))


def test_survey_on_every_other_frame(tiny_site_no_calibration, tiny_prior, tiny_survey, tmp_path):
    """The tiny sweep with a frame every two frames' travel: the survey still works, poses.csv says which
    frames were refined, and the error stays at the every-frame survey's level."""
    from dataclasses import replace

    rig = load_rig(tiny_site_no_calibration / "truth" / "rig.yaml")
    sweep = load_sweep(load_site(tiny_site_no_calibration), rig)
    per = float(np.median(np.diff(swing_travel_deg(sweep.readings_deg, sweep.timestamps_s))))
    cfg = replace(FAST, frame_step_deg=2 * per)
    r = sr.run(
        tiny_site_no_calibration,
        tiny_site_no_calibration / "truth" / "rig.yaml",
        tiny_prior,
        tmp_path / "o",
        cfg,
    )
    assert r.summary["frames_used"] < r.summary["frames"]
    rows = list(csv.DictReader(open(tmp_path / "o" / "poses.csv")))
    src = [x["source"] for x in rows]
    assert len(rows) == r.summary["frames"] and src.count("refined") == r.summary["frames_used"]
    assert set(src) == {"refined", "interpolated"} and src[0] == src[-1] == "refined"
    e = ev.evaluate(tmp_path / "o", tiny_site_no_calibration / "truth" / "asbuilt.tif")
    e1 = ev.evaluate(tiny_survey.out_dir, tiny_site_no_calibration / "truth" / "asbuilt.tif")
    assert e["aligned"]["median_abs_cm"] < 2 * e1["aligned"]["median_abs_cm"]


@pytest.mark.slow
def test_full_ba_survey_agrees_with_two_step(tiny_site_no_calibration, tiny_prior, tiny_survey, tmp_path):
    """``--ba full`` on the same site: the same DEM cells to well under the tiny preset's noise."""
    from dataclasses import replace

    r = sr.run(
        tiny_site_no_calibration,
        tiny_site_no_calibration / "truth" / "rig.yaml",
        tiny_prior,
        tmp_path / "full",
        replace(FAST, ba="full"),
    )
    assert r.summary["ba"] == "full"
    a, b = tiny_survey.dem.elevation, r.dem.elevation
    both = np.isfinite(a) & np.isfinite(b)
    assert both.sum() > 0.8 * np.isfinite(a).sum()
    truth = tiny_site_no_calibration / "truth" / "asbuilt.tif"
    e2, ef = ev.evaluate(tiny_survey.out_dir, truth), ev.evaluate(r.out_dir, truth)
    # The issue's bar for the two BAs: median errors within 0.05 cm of each other.
    assert abs(ef["aligned"]["median_abs_cm"] - e2["aligned"]["median_abs_cm"]) < 0.05
    assert abs(ef["median_abs_cm"] - e2["median_abs_cm"]) < 0.05
    # Cell by cell they differ by well under either's error (0.07 against 0.25 cm, median).
    assert np.median(np.abs(a[both] - b[both])) * 100 < 0.5 * e2["aligned"]["median_abs_cm"]


def test_run_still_offers_what_its_callers_import():
    """The CLI, the pipeline and the benchmarks import these from survey.run; each lives in its own module."""
    from inspect_cli.survey import config, frames, poses, sweep

    assert callable(sr.run)
    assert (sr.SurveyConfig, sr.SurveyResult) == (config.SurveyConfig, config.SurveyResult)
    assert (sr.METHODS, sr.BA_MODES) == (config.METHODS, config.BA_MODES)
    assert sr.load_sweep is sweep.load_sweep and sr.kinematic_poses is poses.kinematic_poses
    assert sr.select_frames is frames.select_frames


def test_evaluate_separates_offset_from_shape(tmp_path):
    g = Grid(0.0, 0.0, 0.05, 120, 100)
    X, Y = g.centers()
    ref = 0.3 * X + 0.1 * np.sin(3 * Y) + 1.0
    write_dem(tmp_path / "ref.tif", Dem(g, {"elevation": ref}))
    # Survey: the reference moved 4 cm up (a placement error), plus 2 mm of noise (the shape error).
    rng = np.random.default_rng(1)
    surv = ref + 0.04 + rng.normal(0, 0.002, ref.shape)
    surv[:10] = np.nan
    write_dem(
        tmp_path / "s.tif",
        Dem(g, {"elevation": surv, "sigma": np.full_like(ref, 0.002), "count": np.ones_like(ref)}),
    )
    r = ev.evaluate(tmp_path / "s.tif", tmp_path / "ref.tif")
    assert set(ev.STAT_KEYS) <= set(r) and set(ev.STAT_KEYS) <= set(r["aligned"])
    assert r["median_abs_cm"] == pytest.approx(4.0, abs=0.05)
    assert r["mean_cm"] == pytest.approx(4.0, abs=0.05)
    assert r["aligned"]["median_abs_cm"] < 0.2
    assert r["aligned"]["std_cm"] == pytest.approx(0.2, abs=0.03)
    assert r["aligned"]["translation_m"][2] == pytest.approx(-0.04, abs=0.005)
    assert r["coverage"] == pytest.approx(0.9, abs=0.01)
    # Checkpoints: the same figures from a CSV of x, y, z.
    with open(tmp_path / "cp.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["x", "y", "z"])
        for x, y in rng.uniform([0.5, 1.0], [5.5, 4.3], (300, 2)):
            w.writerow([x, y, 0.3 * x + 0.1 * np.sin(3 * y) + 1.0])
    c = ev.evaluate(tmp_path / "s.tif", tmp_path / "cp.csv")
    assert c["count"] == 300
    assert c["median_abs_cm"] == pytest.approx(4.0, abs=0.1)
    assert c["aligned"]["median_abs_cm"] < 0.3


def test_evaluate_leaves_out_gap_filled_cells(tmp_path):
    """The prior's interpolated cells (band 'filled') are not measurements and must not count."""
    g = Grid(0.0, 0.0, 0.1, 50, 40)
    X, Y = g.centers()
    ref = 0.2 * X + 0.5
    write_dem(tmp_path / "ref.tif", Dem(g, {"elevation": ref}))
    dem = ref + 0.01
    filled = np.zeros_like(ref)
    filled[:, :10] = 1.0
    dem[:, :10] += 0.5  # interpolation far off the truth
    write_dem(
        tmp_path / "p.tif", Dem(g, {"elevation": dem, "sigma": np.full_like(ref, 0.01), "filled": filled})
    )
    r = ev.evaluate(tmp_path / "p.tif", tmp_path / "ref.tif")
    assert r["count"] == 40 * 40
    assert r["median_abs_cm"] == pytest.approx(1.0, abs=1e-3)
    assert r["std_cm"] < 1e-3


# ---------------------------------------------------------------------------------------- pipeline


def _klt_noise_px(site, noise_dn: float) -> float:
    """RMS over the FAST corners of the sweep's left images (the pose step's, at full resolution as the
    tiny preset tracks) of a KLT patch's per-axis error from ``noise_dn`` of noise in both images."""
    half = FAST.klt.half_px
    var = []
    for p in sorted((site / "survey" / "left").glob("*.png")):
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        assert img.shape[1] <= FAST.track_width_px  # tracked at full resolution
        uv, _ = tk.detect_fast(
            img, FAST.features_per_image, threshold=FAST.fast_threshold, border_px=half + 4
        )
        gy, gx = np.gradient(img.astype(np.float64))
        u, v = np.round(uv).astype(int).T
        a, b, c = (
            cv2.boxFilter(
                g, -1, (2 * half + 1, 2 * half + 1), normalize=False, borderType=cv2.BORDER_CONSTANT
            )[v, u]
            for g in (gx * gx, gx * gy, gy * gy)
        )
        # half the trace of (sum g g^T)^-1: the mean variance of the two axes, per unit noise variance
        var.append(0.5 * (a + c) / (a * c - b * b))
    return float(np.sqrt(2 * noise_dn**2 * np.mean(np.concatenate(var))))


@pytest.mark.slow
def test_survey_tiny_end_to_end(tiny_site_no_calibration, tiny_survey, tiny_prior):
    r = tiny_survey
    out = r.out_dir
    for f in ("cloud.ply", "cloud.las", "dem.tif", "poses.csv", "survey.json"):
        assert (out / f).is_file(), f
    s = json.loads((out / "survey.json").read_text())
    for k in ("timings_s", "area_m2", "s_per_m2", "points", "features", "tracks", "residual_rms_px"):
        assert k in s, k
    assert "bundle_adjustment" in s["timings_s"]
    assert s["area_m2"] > 3.0 and s["points"] > 1000
    assert s["s_per_m2"] == pytest.approx(s["seconds"] / s["area_m2"], rel=1e-3)
    dem = read_dem(out / "dem.tif")
    assert list(dem.bands) == ["elevation", "sigma", "count"]
    # Area = valid cells x cell area.
    assert s["area_m2"] == pytest.approx(np.isfinite(dem.elevation).sum() * 0.05**2)
    # Poses: the BA moved the joint-reading poses (2 degree swing noise) towards the truth.
    TL, _ = truth_poses(tiny_site_no_calibration)
    rig = load_rig(tiny_site_no_calibration / "truth" / "rig.yaml")
    sweep = load_sweep(load_site(tiny_site_no_calibration), rig)
    T_kin = kinematic_poses(rig, sweep.readings_deg)
    rot0, _ = pose_error(T_kin, TL)
    rot1, _ = pose_error(r.T_vehicle_left, TL)
    assert np.median(rot1) < 0.5 * np.median(rot0)
    # Residual RMS after step one against the noise the simulator put in: ``noise_dn`` grey levels in
    # both the keyframe's patch and the target move an 11 x 11 KLT patch by sigma_u per axis,
    # sigma_u^2 = 2 noise_dn^2 [(sum g g^T)^-1]_axis over the patch's gradients g (the affine and gain
    # terms hardly couple to the shift of a centred patch). The BA fits about a third of the numbers
    # measured (3 per point, 6 per frame), which takes the RMS to ~0.8 sigma_u; wrong poses, a wrong
    # camera or outliers let through would raise it: between 0.5 and 1.5 sigma_u.
    from inspect_cli.simulate.run import config_for

    sigma_u = _klt_noise_px(tiny_site_no_calibration, config_for("smooth-slope", "tiny", 0).noise_dn)
    assert 0.5 * sigma_u < s["residual_rms_px"]["poses"] < 1.5 * sigma_u
    # Accuracy vs truth. At the tiny preset one pixel is ~2 cm on the ground (4x the standard
    # preset's), so the bounds here are 4x looser than the issue's targets at standard.
    e = ev.evaluate(out, tiny_site_no_calibration / "truth" / "asbuilt.tif")
    assert e["aligned"]["median_abs_cm"] < 1.5
    assert e["median_abs_cm"] < 4.0
    # Better than the LiDAR prior it was seeded with.
    p = ev.evaluate(tiny_prior, tiny_site_no_calibration / "truth" / "asbuilt.tif")
    assert e["aligned"]["median_abs_cm"] < p["aligned"]["median_abs_cm"]


@pytest.mark.slow
def test_single_view_baseline(tiny_site_no_calibration, tiny_prior, tmp_path):
    r = sr.run(
        tiny_site_no_calibration,
        tiny_site_no_calibration / "truth" / "rig.yaml",
        tiny_prior,
        tmp_path / "sv",
        SurveyConfig(method="single-view"),
    )
    assert r.summary["method"] == "single-view" and r.summary["points"] > 1000
    e = ev.evaluate(tmp_path / "sv", tiny_site_no_calibration / "truth" / "asbuilt.tif")
    # One stereo pair at 320x180, 0.25 m baseline, 4-9 m range: a few cm.
    assert e["aligned"]["median_abs_cm"] < 5.0


# ---------------------------------------------------------------------------------------- bad input


def _copy(site, tmp_path):
    dst = tmp_path / "site"
    shutil.copytree(site, dst, ignore=shutil.ignore_patterns("lidar", "truth", "calibration", "design"))
    return dst


def _edit_frames(site, fn):
    p = site / "survey" / "frames.csv"
    rows = list(csv.reader(open(p)))
    rows = fn(rows)
    with open(p, "w", newline="") as f:
        csv.writer(f).writerows(rows)


@pytest.mark.parametrize(
    "case", ["missing_image", "empty_image_cell", "size_mismatch", "no_cameras", "too_few_frames"]
)
def test_bad_input_names_the_file_and_writes_nothing(tiny_site_no_calibration, tiny_prior, tmp_path, case):
    site = _copy(tiny_site_no_calibration, tmp_path)
    rig = tiny_site_no_calibration / "truth" / "rig.yaml"
    expect = InputDataError
    if case == "missing_image":
        (site / "survey" / "right" / "000003.png").unlink()
        words = "000003.png"
    elif case == "empty_image_cell":
        _edit_frames(
            site,
            lambda rows: [rows[0]] + [r[:6] + ["", r[7]] if i == 2 else r for i, r in enumerate(rows[1:])],
        )
        words = "image_left"
    elif case == "size_mismatch":
        img = cv2.imread(str(site / "survey" / "right" / "000000.png"), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(site / "survey" / "right" / "000000.png"), img[:-10])
        words = "000000.png"
    elif case == "no_cameras":
        text = (tiny_site_no_calibration / "truth" / "rig.yaml").read_text()
        d = __import__("yaml").safe_load(text)
        d["cameras"].pop("right")
        rig = tmp_path / "rig.yaml"
        rig.write_text(__import__("yaml").safe_dump(d))
        words = "right"
    else:
        _edit_frames(site, lambda rows: rows[:3])
        expect = DegenerateCaptureError
        words = "at least 3"
    out = tmp_path / "out"
    with pytest.raises(expect) as err:
        sr.run(site, rig, tiny_prior, out, FAST)
    assert words in str(err.value)
    assert not out.exists()
    assert not any(p.name.startswith(".out") for p in tmp_path.iterdir())


# ---------------------------------------------------------------------------------------- CLI


def test_cli_help():
    from inspect_cli.cli.main import app

    runner = CliRunner()
    for cmd in ("survey", "evaluate"):
        r = runner.invoke(app, [cmd, "--help"])
        assert r.exit_code == 0, r.output
        assert "--json" in r.output


@pytest.mark.slow
def test_cli_survey_and_evaluate(tiny_site_no_calibration, tiny_prior, tmp_path):
    from inspect_cli.cli.main import app

    runner = CliRunner()
    out = tmp_path / "o"
    args = [
        "-q",
        "survey",
        str(tiny_site_no_calibration),
        "--rig",
        str(tiny_site_no_calibration / "truth" / "rig.yaml"),
        "--prior",
        str(tiny_prior),
        "-o",
        str(out),
    ]
    r = runner.invoke(app, [*args, "--method", "single-view", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["method"] == "single-view" and "bundle_adjustment" in s["timings_s"]
    # The folder exists now: a second run without --force is refused with a clear message.
    r = runner.invoke(app, [*args, "--method", "single-view"])
    assert r.exit_code == 1 and "--force" in r.output
    r = runner.invoke(
        app,
        [
            "-q",
            "evaluate",
            str(out),
            "--reference",
            str(tiny_site_no_calibration / "truth" / "asbuilt.tif"),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    e = json.loads(r.stdout)
    assert e["count"] > 100 and "aligned" in e
    r = runner.invoke(
        app,
        [
            "-q",
            "evaluate",
            str(tmp_path / "nope"),
            "--reference",
            str(tiny_site_no_calibration / "truth" / "asbuilt.tif"),
        ],
    )
    assert r.exit_code == 1 and "nope" in r.output


def test_cli_survey_bad_method(tiny_site_no_calibration, tiny_prior, tmp_path):
    from inspect_cli.cli.main import app

    r = CliRunner().invoke(
        app,
        [
            "survey",
            str(tiny_site_no_calibration),
            "--prior",
            str(tiny_prior),
            "-o",
            str(tmp_path / "o"),
            "--method",
            "magic",
        ],
    )
    assert r.exit_code == 1 and "--method" in r.output
    assert not (tmp_path / "o").exists()
    base = ["survey", str(tiny_site_no_calibration), "--prior", str(tiny_prior), "-o", str(tmp_path / "o")]
    for bad in ("-1", "nan"):
        r = CliRunner().invoke(app, [*base, "--frame-step", bad])
        assert r.exit_code == 1 and "--frame-step" in r.output
    r = CliRunner().invoke(app, [*base, "--threads", "0"])
    assert r.exit_code == 1 and "--threads" in r.output
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_blurred_frames_are_detected_and_dropped(tmp_path, tiny_prior):
    """A quarter of the frames motion-blurred (9-16 px): the variance-of-Laplacian check finds exactly those."""
    from inspect_cli.simulate.run import config_for, simulate

    site = tmp_path / "blur"
    simulate(site, config_for("smooth-slope", "tiny", 0, calibration=False, blur_fraction=0.25))
    truth = sorted(int(r[0]) for r in list(csv.reader(open(site / "truth" / "blurred_frames.csv")))[1:])
    assert len(truth) == 3
    from dataclasses import replace

    # every frame examined: each blurred one must be found
    r = sr.run(
        site, site / "truth" / "rig.yaml", tiny_prior, tmp_path / "out", replace(FAST, frame_step_deg=0.0)
    )
    assert sorted(r.summary["blurred_frames"]) == truth
    assert r.summary["frames_used"] == 12 - len(truth)
    # Every other frame: a blurred one is replaced by a sharp neighbour, never used.
    rig = load_rig(site / "truth" / "rig.yaml")
    sweep = load_sweep(load_site(site), rig)
    travel = swing_travel_deg(sweep.readings_deg, sweep.timestamps_s)
    cfg = SurveyConfig(frame_step_deg=1.5 * float(np.median(np.diff(travel))))
    images, kept, blurred, examined = select_frames(sweep, 0, cfg)
    assert set(blurred) <= set(truth) and not set(kept) & set(truth)
    assert sorted(images.left) == kept.tolist()
    # Every frame decoded is either used or reported blurred, and some blurred frame was met.
    assert examined == len(kept) + len(blurred) and len(blurred) >= 1
    # No two used frames further apart than the spacing allows once a blurred one is skipped.
    assert np.diff(travel[kept]).max() <= 3 * cfg.frame_step_deg
    e = ev.evaluate(tmp_path / "out", site / "truth" / "asbuilt.tif")
    assert e["aligned"]["median_abs_cm"] < 1.5
