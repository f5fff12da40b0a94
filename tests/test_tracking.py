"""Affine KLT, FAST bucketing and prior-seeded prediction, against synthetic warps and the simulator's truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from sim_truth import truth_poses

from inspect_cli.io.dem import Dem, Grid, read_dem
from inspect_cli.io.tables import read_frames
from inspect_cli.rig import load_rig
from inspect_cli.survey import klt as tk


def _texture(rng, h=240, w=320, blur=1.5):
    return cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), blur)


def test_bucket_spreads_and_ranks():
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 100, (1000, 2))
    score = rng.uniform(0, 1, 1000)
    sel, s = tk.bucket(uv, score, (100, 100), 40, (2, 2))
    assert len(sel) == 40
    # 10 per quadrant, each the best of its quadrant.
    q = (sel[:, 0] >= 50).astype(int) + 2 * (sel[:, 1] >= 50)
    assert np.all(np.bincount(q, minlength=4) == 10)
    for k in range(4):
        allq = (uv[:, 0] >= 50).astype(int) + 2 * (uv[:, 1] >= 50) == k
        assert s[q == k].min() >= np.sort(score[allq])[-10] - 1e-12


def test_sample_is_bilinear():
    rng = np.random.default_rng(1)
    img = rng.uniform(0, 255, (50, 60)).astype(np.float32)
    x = rng.uniform(1, 58, 500)
    y = rng.uniform(1, 48, 500)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    ax, ay = x - x0, y - y0
    ref = (
        img[y0, x0] * (1 - ax) * (1 - ay)
        + img[y0, x0 + 1] * ax * (1 - ay)
        + img[y0 + 1, x0] * (1 - ax) * ay
        + img[y0 + 1, x0 + 1] * ax * ay
    )
    # cv2.remap interpolates with 1/32-pixel weights: error below 1/64 of the local gradient range.
    assert np.max(np.abs(tk.sample(img, x, y) - ref)) < 255 / 32
    assert np.isnan(tk.sample(img, np.array([-5.0]), np.array([3.0]))[0])


@pytest.mark.parametrize("gain,bias", [(1.0, 0.0), (1.15, -12.0)])
def test_affine_klt_recovers_known_warp(gain, bias):
    rng = np.random.default_rng(2)
    ref = _texture(rng)
    # Target = ref under a known affine (rotation 6 deg, 8% scale, shear) and a gain/bias change.
    A_true = np.array([[1.08 * np.cos(0.1), -np.sin(0.1) + 0.05], [np.sin(0.1), 0.95 * np.cos(0.1)]])
    t_true = np.array([7.3, -4.6])
    c0 = np.array([160.0, 120.0])
    # x_tgt = c0 + t + A (x_ref - c0)
    M = np.hstack([A_true, (c0 + t_true - A_true @ c0)[:, None]])
    tgt = cv2.warpAffine(ref, M, (320, 240), flags=cv2.INTER_CUBIC) * gain + bias
    uv = np.stack(np.meshgrid(np.arange(110, 211, 20.0), np.arange(80, 161, 20.0)), -1).reshape(-1, 2)
    truth = uv @ A_true.T + M[:, 2]
    n = len(uv)
    cfg = tk.KltConfig(levels=3)
    # Start 3 px off with the identity: the pyramid and the affine model must close the gap.
    res = tk.track_fb(
        tk.pyramid(ref, 3), tk.pyramid(tgt, 3), uv, truth + 3.0, np.broadcast_to(np.eye(2), (n, 2, 2)), cfg
    )
    assert res.ok.mean() > 0.9
    err = np.linalg.norm(res.uv_px[res.ok] - truth[res.ok], axis=1)
    # Noise-free images: only the 1/32-pixel interpolation of cv2.remap and the cubic resampling remain.
    assert np.median(err) < 0.05
    # The shape of an 11x11 patch is much less constrained than its centre.
    assert np.median(np.abs(res.A[res.ok] - A_true)) < 0.02
    assert np.allclose(res.A[res.ok], A_true, atol=0.06)
    assert np.all(res.ncc[res.ok] > 0.98)


def test_ncc_and_fb_reject_wrong_texture():
    rng = np.random.default_rng(3)
    ref = _texture(rng)
    other = _texture(np.random.default_rng(99))
    uv = rng.uniform(40, 200, (200, 2))
    res = tk.track_fb(
        tk.pyramid(ref, 2),
        tk.pyramid(other, 2),
        uv,
        uv,
        np.broadcast_to(np.eye(2), (200, 2, 2)),
        tk.KltConfig(levels=2),
    )
    assert res.ok.mean() < 0.05


def test_prior_surface_intersects_a_plane():
    g = Grid(0.0, -5.0, 0.1, 100, 100)
    X, Y = g.centers()
    z = 0.3 * X - 0.2 * Y + 1.0
    surf = tk.PriorSurface(Dem(g, {"elevation": z}))
    rng = np.random.default_rng(4)
    o = np.column_stack([rng.uniform(2, 8, 50), rng.uniform(-3, 3, 50), np.full(50, 6.0)])
    d = np.column_stack([rng.normal(0, 0.2, 50), rng.normal(0, 0.2, 50), -np.ones(50)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p, ok = surf.intersect(o, d)
    assert ok.all()
    assert np.allclose(p[:, 2], 0.3 * p[:, 0] - 0.2 * p[:, 1] + 1.0, atol=1e-4)
    n = surf.normal(p[:, 0], p[:, 1])
    assert np.allclose(n, np.array([-0.3, 0.2, 1.0]) / np.linalg.norm([-0.3, 0.2, 1.0]), atol=1e-6)


def _degraded_prior(site, rng):
    """A LiDAR-like prior for tests only: the truth smoothed, with 2 cm noise and a 3 cm offset."""
    from scipy.ndimage import gaussian_filter

    t = read_dem(site / "truth" / "asbuilt.tif")
    z = gaussian_filter(t.elevation, 2.0) + rng.normal(0, 0.02, t.elevation.shape) + 0.03
    return Dem(t.grid, {"elevation": z})


@pytest.mark.slow
@pytest.mark.parametrize("prior_kind", ["truth", "degraded"])
def test_tracking_matches_truth_projection(tiny_site_no_calibration, prior_kind):
    """Tracked positions vs the projection of the true surface point with the true poses.

    The truth point is the reference ray's intersection with truth/asbuilt.tif (bilinear on 5 cm
    cells, the renderer uses the triangle mesh of the same vertices), so part of the remaining
    error is that interpolation, not the tracker. Image noise is 2 grey levels on 11x11 patches.
    """
    TL, TR = truth_poses(tiny_site_no_calibration)
    rig = load_rig(tiny_site_no_calibration / "truth" / "rig.yaml")
    L, R = rig.camera("left"), rig.camera("right")
    truth_surf = tk.PriorSurface(read_dem(tiny_site_no_calibration / "truth" / "asbuilt.tif"))
    prior = (
        truth_surf
        if prior_kind == "truth"
        else tk.PriorSurface(_degraded_prior(tiny_site_no_calibration, np.random.default_rng(5)))
    )
    fr = read_frames(tiny_site_no_calibration / "survey" / "frames.csv")

    def img(cam, k):
        return cv2.imread(
            str(tiny_site_no_calibration / "survey" / fr[f"{cam}_image"][k]), cv2.IMREAD_GRAYSCALE
        )

    i0 = img("left", 0)
    uv, _ = tk.detect_fast(i0, 400)
    assert len(uv) > 80
    P0 = tk.pyramid(i0, 3)
    rays = tk.ref_rays(L, TL[0], uv)
    X_true, ok_true = truth_surf.intersect(rays.origin, rays.d[0])
    for cam, k, T, C in (("right", 0, TR[0], R), ("left", 1, TL[1], L), ("left", 2, TL[2], L)):
        uv_pred, A, _, ok = tk.predict(prior, rays, C, T)
        truth_uv, _ = tk.project_vehicle(C, T, X_true)
        ok &= ok_true & tk.in_image(C, uv_pred, 10)
        res = tk.track_fb(P0, tk.pyramid(img(cam, k), 3), uv[ok], uv_pred[ok], A[ok], tk.KltConfig(levels=3))
        assert res.ok.mean() > 0.6, (cam, k)
        err = np.linalg.norm(res.uv_px[res.ok] - truth_uv[ok][res.ok], axis=1)
        assert np.median(err) < 0.25, (cam, k, np.median(err))
        assert np.mean(err < 0.3) > 0.7, (cam, k)
        # The KLT's own sigma is the right order: the errors are not many times larger.
        assert np.median(err) < 4 * np.median(res.sigma_px[res.ok])


def test_coarse_levels_that_leave_the_image_do_not_reject_border_patches():
    """A patch 12 px from the border is whole at the finest level but not at the coarser ones.

    Those levels are skipped for it (the finer ones still close a 1.5 px gap), instead of rejecting
    the track, which lost the border strip of every image before.
    """
    rng = np.random.default_rng(7)
    ref = _texture(rng, 240, 320)
    M = np.float32([[1, 0, 1.5], [0, 1, -1.0]])
    tgt = cv2.warpAffine(ref, M, (320, 240), flags=cv2.INTER_CUBIC)
    uv = np.column_stack([np.full(20, 14.0), np.linspace(40, 200, 20)])
    truth = uv + [1.5, -1.0]
    A = np.broadcast_to(np.eye(2), (20, 2, 2))
    res = tk.track_fb(tk.pyramid(ref, 4), tk.pyramid(tgt, 4), uv, uv, A, tk.KltConfig(levels=4))
    assert res.ok.all()
    assert np.max(np.linalg.norm(res.uv_px - truth, axis=1)) < 0.1


def test_inverse_compositional_sigma_follows_the_noise():
    """The KLT's sigma grows with the image noise, and is the right order for the error it claims.

    Noise of 1 and 2 grey levels on both images of a texture of ~20 grey levels' contrast: every patch
    is tracked at both. Twice the noise gives a bit under twice the sigma (interpolation leaves a
    floor). For a 2D Gaussian error of per-axis sigma s the median distance is 1.18 s.
    """
    rng = np.random.default_rng(8)
    ref = _texture(rng, 240, 320, blur=2.0)
    uv = np.stack(np.meshgrid(np.arange(40, 281, 12.0), np.arange(40, 201, 12.0)), -1).reshape(-1, 2)
    n = len(uv)
    A = np.broadcast_to(np.eye(2), (n, 2, 2))
    out = []
    for noise in (1.0, 2.0):
        tgt = ref + rng.normal(0, noise, ref.shape).astype(np.float32)
        src = ref + rng.normal(0, noise, ref.shape).astype(np.float32)
        res = tk.track(tk.templates([src], uv, 5), [tgt], uv + 0.4, A, tk.KltConfig(levels=1))
        assert res.ok.mean() > 0.95
        err = np.linalg.norm(res.uv_px[res.ok] - uv[res.ok], axis=1)
        out.append((np.median(res.sigma_px[res.ok]), np.median(err)))
    (s1, e1), (s2, e2) = out
    assert 1.4 < s2 / s1 < 2.5
    assert 1.4 < e2 / e1 < 3.0
    for s, e in out:
        assert 1 / 3 < e / (1.18 * s) < 3
