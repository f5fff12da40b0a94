"""Sweeps and stations: where in a recording the machine stands still, from its GNSS arc or its tracks' odometry.

The GNSS antenna rides on the cabin, so it moves on every swing: a moving antenna is not a driving
machine. While the tracks stand still the antenna stays on a circle about the swing axis,

    p(t) = C + R(swing(t)) b,                                  (C: swing axis, |b|: antenna radius)

which is linear in (C, b). In a sliding window the fit's residual stays at the GNSS noise while C is
fixed; driving moves C, which no constant C explains (nor a b longer than the machine). Odometry, when
recorded, says driving directly (speed or yaw rate). Still windows make runs; a run at least
``min_duration_s`` long is a sweep, and each sweep of a recording becomes a station.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .config import StationConfig

WHITE_NOISE_RMS_FACTOR = 1.5
"""Residual RMS over the reported sigma above which a window is not still: white noise of that sigma
exceeds it with less than 0.1 % chance over 25 fixes or more (chi-square, 2n - 4 degrees of freedom)."""
OUTLIER_SIGMAS = 3.0
"""A fix further from the sweep's arc than this many of its expected scatter is no longer of the sweep."""
MIN_FIXES = 5
"""Fewest fixes in a window for a fit of its four unknowns; fewer and the window says nothing."""


@dataclass(frozen=True)
class Sweep:
    """One stretch of a recording with the machine standing still."""

    start_ns: int
    end_ns: int
    swing_axis_en: tuple[float, float] | None
    """The swing axis (centre of the antenna's arc) in grid easting, northing; None without GNSS."""
    antenna_radius: float | None
    """Distance of the antenna from the swing axis, CRS units; None without GNSS."""
    residual_rms: float | None
    """RMS of the arc fit over the whole sweep, CRS units."""

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9


@dataclass(frozen=True)
class Segmentation:
    """The recording cut into sweeps."""

    sweeps: tuple[Sweep, ...]
    method: str
    """``gnss``, ``odometry``, ``gnss+odometry``, or ``none`` (neither recorded: one sweep over everything)."""
    span_ns: tuple[int, int]
    """The time the deciding streams cover."""
    moving_s: float
    """Time judged driving (or too short to be a sweep)."""

    def sweep_of(self, t_ns: np.ndarray) -> np.ndarray:
        """Index of the sweep holding each instant ``(N,)``, -1 where none does."""
        t = np.asarray(t_ns, np.int64)
        out = np.full(t.size, -1, np.int64)
        for k, s in enumerate(self.sweeps):
            out[(t >= s.start_ns) & (t <= s.end_ns)] = k
        return out


def arc_fit(
    p: np.ndarray, swing_rad: np.ndarray, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares fits of ``p = C + R(swing) b`` over K windows at once.

    ``p`` ``(K, M, 2)``, ``swing_rad`` ``(K, M)``, ``mask`` ``(K, M)`` (which of the M slots are fixes).
    Returns C ``(K, 2)``, b ``(K, 2)`` and the residual RMS ``(K,)``. A window whose swing hardly moves
    cannot tell C from b: a small ridge on b then puts the position in C.
    """
    n = mask.sum(axis=1)
    w = mask.astype(np.float64)
    mean = np.einsum("km,kmi->ki", w, p) / np.maximum(n, 1)[:, None]
    q = (p - mean[:, None, :]) * w[..., None]
    c, s = np.cos(swing_rad), np.sin(swing_rad)
    A = np.zeros((*swing_rad.shape, 2, 4))
    A[..., 0, 0] = 1.0
    A[..., 1, 1] = 1.0
    A[..., 0, 2], A[..., 0, 3] = c, -s
    A[..., 1, 2], A[..., 1, 3] = s, c
    A *= w[..., None, None]
    N = np.einsum("kmij,kmil->kjl", A, A)
    N[:, 2, 2] += 1e-9 * np.maximum(n, 1)
    N[:, 3, 3] += 1e-9 * np.maximum(n, 1)
    N[:, 0, 0] += n == 0
    N[:, 1, 1] += n == 0
    x = np.linalg.solve(N, np.einsum("kmij,kmi->kj", A, q)[..., None])[..., 0]
    r = (q - np.einsum("kmij,kj->kmi", A, x)) * w[..., None]
    rms = np.sqrt(np.einsum("kmi,kmi->k", r, r) / np.maximum(n, 1))
    return mean + x[:, :2], x[:, 2:], rms


def segment(
    cfg: StationConfig,
    fix_t_ns: np.ndarray | None = None,
    fix_en: np.ndarray | None = None,
    fix_sigma: np.ndarray | None = None,
    fix_swing_rad: np.ndarray | None = None,
    fix_angle_sigma_rad: np.ndarray | float = 0.0,
    odom_t_ns: np.ndarray | None = None,
    odom_speed_mps: np.ndarray | None = None,
    odom_yaw_rate_rad_s: np.ndarray | None = None,
) -> Segmentation:
    """Cut a recording into stationary sweeps.

    Parameters
    ----------
    cfg
        Window, thresholds and the shortest sweep.
    fix_t_ns, fix_en, fix_sigma, fix_swing_rad, fix_angle_sigma_rad
        GNSS fixes: stamps ``(N,)``, grid easting/northing ``(N, 2)``, horizontal sigma ``(N,)`` (NaN when
        unknown), the angle that turns the antenna about the swing axis at each fix ``(N,)`` (the cabin's
        yaw from a GNSS heading, or the swing reading; zeros for a machine without either; NaN: the fix
        is not used) and that angle's sigma (scalar or ``(N,)``), which moves the antenna by radius x sigma.
    odom_t_ns, odom_speed_mps, odom_yaw_rate_rad_s
        Odometry of the tracks: stamps, horizontal speed and yaw rate ``(M,)``.
    """
    has_gnss = fix_t_ns is not None and len(fix_t_ns) > 0
    has_odom = odom_t_ns is not None and len(odom_t_ns) > 0
    if not has_gnss and not has_odom:
        return Segmentation((), "none", (0, 0), 0.0)
    spans = []
    if has_gnss:
        good = np.all(np.isfinite(fix_en), axis=1) & np.isfinite(fix_swing_rad)
        t_g, p_g = np.asarray(fix_t_ns, np.int64)[good], np.asarray(fix_en, float)[good]
        s_g, sig_g = np.asarray(fix_swing_rad, float)[good], np.asarray(fix_sigma, float)[good]
        sa_g = np.broadcast_to(np.asarray(fix_angle_sigma_rad, float), np.shape(fix_swing_rad))[good]
        if t_g.size:
            spans.append((int(t_g[0]), int(t_g[-1])))
    if has_odom:
        spans.append((int(odom_t_ns[0]), int(odom_t_ns[-1])))
    if not spans:
        return Segmentation((), "gnss", (0, 0), 0.0)
    t_lo, t_hi = min(a for a, _ in spans), max(b for _, b in spans)
    intervals = [(t_lo, t_hi)]
    if has_gnss:
        intervals = _gnss_intervals(cfg, t_g, p_g, s_g, sig_g, sa_g) if t_g.size else []
    if has_odom:
        intervals = _intersect(
            intervals, _odometry_intervals(cfg, odom_t_ns, odom_speed_mps, odom_yaw_rate_rad_s, t_lo, t_hi)
        )
    sweeps = [(a, b) for a, b in intervals if (b - a) / 1e9 >= cfg.min_duration_s]
    out = []
    for a, b in sweeps:
        if has_gnss:
            sel = (t_g >= a) & (t_g <= b)
            C, bb, rms = arc_fit(p_g[sel][None], s_g[sel][None], np.ones((1, int(sel.sum())), bool))
            out.append(Sweep(a, b, (float(C[0, 0]), float(C[0, 1])), float(np.hypot(*bb[0])), float(rms[0])))
        else:
            out.append(Sweep(a, b, None, None, None))
    method = "+".join(m for m, h in (("gnss", has_gnss), ("odometry", has_odom)) if h)
    kept = sum(s.end_ns - s.start_ns for s in out)
    return Segmentation(tuple(out), method, (t_lo, t_hi), (t_hi - t_lo - kept) / 1e9)


def _gnss_intervals(cfg: StationConfig, t, p, s, sig, sig_angle) -> list[tuple[int, int]]:
    """Still stretches from the arc fit: runs of still windows, each grown fix by fix to where its own fit breaks.

    A window can pass with a little motion at its edge (the RMS dilutes it), so a run only vouches for
    the time between its windows' centres; from there the run's fit is followed outwards while each fix
    stays within its expected scatter, which places the ends of a sweep to the fix.
    """
    t_lo, t_hi = int(t[0]), int(t[-1])
    half = int(round(cfg.window_s * 1e9 / 2))
    stride = max(1, half // 3)
    if t_hi - t_lo < 2 * half:
        centres = np.array([(t_lo + t_hi) // 2], np.int64)
    else:
        # The last centre exactly half a window before the end, so that a still end reaches the end.
        centres = np.unique(np.r_[np.arange(t_lo + half, t_hi - half, stride, dtype=np.int64), t_hi - half])
    still = _gnss_still(cfg, centres, half, t, p, s, sig, sig_angle)
    out: list[tuple[int, int]] = []
    for a, b in _runs(still):
        core = (t >= centres[a] - (half if a == 0 else 0)) & (
            t <= centres[b] + (half if b == centres.size - 1 else 0)
        )
        i = np.flatnonzero(core)
        C, bb, _ = arc_fit(p[core][None], s[core][None], np.ones((1, i.size), bool))
        c, sn = np.cos(s), np.sin(s)
        model = C[0] + np.stack([c * bb[0, 0] - sn * bb[0, 1], sn * bb[0, 0] + c * bb[0, 1]], 1)
        res = np.hypot(*(p - model).T)
        scatter = np.hypot(np.nan_to_num(sig, nan=0.0), np.hypot(*bb[0]) * sig_angle)
        ok = res <= np.maximum(cfg.tolerance_m, OUTLIER_SIGMAS * scatter)
        before = np.flatnonzero(~ok[: i[0]])
        after = np.flatnonzero(~ok[i[-1] + 1 :])
        lo = int(t[before[-1] + 1]) if before.size else t_lo
        hi = int(t[i[-1] + after[0]]) if after.size else t_hi
        if out and lo <= out[-1][1]:
            out[-1] = (out[-1][0], max(hi, out[-1][1]))
        else:
            out.append((lo, hi))
    return out


def _odometry_intervals(
    cfg: StationConfig, t_ns, speed, yaw_rate, t_lo: int, t_hi: int
) -> list[tuple[int, int]]:
    """Still stretches between odometry samples that say the tracks move."""
    t = np.asarray(t_ns, np.int64)
    moving = (np.abs(np.asarray(speed)) > cfg.speed_mps) | (
        np.abs(np.asarray(yaw_rate)) > np.radians(cfg.yaw_rate_deg_s)
    )
    edges = np.r_[t_lo - 1, t[moving], t_hi + 1]
    return [(int(a) + 1, int(b) - 1) for a, b in zip(edges[:-1], edges[1:], strict=True) if b - a > 2]


def _intersect(a: list[tuple[int, int]], b: list[tuple[int, int]]) -> list[tuple[int, int]]:
    out = []
    for a0, a1 in a:
        for b0, b1 in b:
            lo, hi = max(a0, b0), min(a1, b1)
            if lo < hi:
                out.append((lo, hi))
    return sorted(out)


def _gnss_still(cfg, centres, half, t, p, s, sig, sig_angle) -> np.ndarray:
    i0 = np.searchsorted(t, centres - half)
    i1 = np.searchsorted(t, centres + half, side="right")
    n = i1 - i0
    M = max(1, int(n.max(initial=0)))
    idx = np.minimum(i0[:, None] + np.arange(M)[None, :], max(0, t.size - 1))
    mask = np.arange(M)[None, :] < n[:, None]
    if t.size == 0:
        return np.zeros(centres.size, bool)
    _, b, rms = arc_fit(p[idx], s[idx], mask)
    radius = np.hypot(b[:, 0], b[:, 1])
    # Each fix's expected scatter: the receiver's sigma and the angle's error carried out to the antenna.
    scatter = np.hypot(np.nan_to_num(sig[idx], nan=0.0), radius[:, None] * sig_angle[idx])
    sig_w = np.where(mask, scatter, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an empty window: its count already rules it out
        rms_expected = np.sqrt(np.nanmean(sig_w**2, axis=1))
    tol = np.maximum(cfg.tolerance_m, WHITE_NOISE_RMS_FACTOR * np.nan_to_num(rms_expected, nan=0.0))
    return (n >= MIN_FIXES) & (rms <= tol) & (radius <= cfg.max_antenna_radius_m)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of every run of True."""
    m = np.r_[False, np.asarray(mask, bool), False]
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(a), int(b) - 1) for a, b in zip(d[::2], d[1::2], strict=True)]
