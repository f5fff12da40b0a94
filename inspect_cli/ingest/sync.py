"""Time: stamps that must increase, stereo pairs matched by stamp, readings interpolated to an instant.

Times are int64 nanoseconds since the epoch throughout, so that differences are exact; they become
float seconds only relative to a nearby origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputDataError


def check_increasing(t_ns: np.ndarray, topic: str) -> None:
    """An InputDataError naming ``topic`` when its stamps do not increase strictly."""
    t = np.asarray(t_ns, dtype=np.int64)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0])
        raise InputDataError(
            f"topic {topic}: header stamps go backwards or repeat at message {i + 2} "
            f"({t[i + 1] / 1e9:.9f} s after {t[i] / 1e9:.9f} s; {bad.size} time(s) in all)"
        )


@dataclass(frozen=True)
class StereoMatch:
    """Left-right pairs of a stereo stream."""

    left: np.ndarray
    """Indices into the left stream, ``(P,)``, increasing."""
    right: np.ndarray
    """Indices into the right stream, ``(P,)``: the partner of each left image."""
    unmatched_left: int
    unmatched_right: int


def match_stereo(t_left_ns: np.ndarray, t_right_ns: np.ndarray, tolerance_ns: int) -> StereoMatch:
    """Pair each left image with the right image nearest in stamp, when each is the other's nearest and within tolerance.

    Mutual nearest neighbours only: a right image is never given to two left images, and a left image
    with two candidates takes the nearer one, so an image that lost its partner stays unpaired rather than
    being paired with the next frame's.
    """
    tl = np.asarray(t_left_ns, dtype=np.int64)
    tr = np.asarray(t_right_ns, dtype=np.int64)
    if tl.size == 0 or tr.size == 0:
        return StereoMatch(np.zeros(0, int), np.zeros(0, int), int(tl.size), int(tr.size))
    r_of_l = _nearest(tr, tl)
    l_of_r = _nearest(tl, tr)
    mutual = l_of_r[r_of_l] == np.arange(tl.size)
    close = np.abs(tr[r_of_l] - tl) <= tolerance_ns
    ok = mutual & close
    left = np.flatnonzero(ok)
    right = r_of_l[ok]
    return StereoMatch(left, right, int(tl.size - left.size), int(tr.size - right.size))


def _nearest(t_ref: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Index of the nearest ``t_ref`` to each query (``t_ref`` increasing); ties go to the earlier one."""
    j = np.clip(np.searchsorted(t_ref, t_query), 1, max(1, t_ref.size - 1))
    if t_ref.size == 1:
        return np.zeros(t_query.size, dtype=np.int64)
    before = t_query - t_ref[j - 1]
    after = t_ref[j] - t_query
    return np.where(after < before, j, j - 1)


def interpolate(
    t_ns: np.ndarray, values: np.ndarray, t_query_ns: np.ndarray, max_gap_ns: int
) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of ``values`` ``(N, k)`` at ``t_query_ns`` ``(M,)``, and where it was allowed.

    A query at a sample's own stamp gets that sample exactly. A query before the first or after the last
    sample, or between two samples further apart than ``max_gap_ns``, is not interpolated: its row is NaN
    and its entry in the returned mask ``(M,)`` False.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    q = np.asarray(t_query_ns, dtype=np.int64)
    out = np.full((q.size, *v.shape[1:]), np.nan)
    if t.size == 0:
        return out, np.zeros(q.size, bool)
    if t.size == 1:
        ok = q == t[0]
        out[ok] = v[0]
        return out, ok
    i = np.clip(np.searchsorted(t, q, side="right") - 1, 0, t.size - 2)
    t0, t1 = t[i], t[i + 1]
    ok = (q >= t[0]) & (q <= t[-1]) & (t1 - t0 <= max_gap_ns)
    # An exact hit on the upper sample needs no gap check: it is a reading at that instant.
    exact_hi = q == t1
    exact_lo = q == t0
    ok |= exact_hi | exact_lo
    w = ((q - t0) / (t1 - t0).astype(np.float64)).reshape(-1, *([1] * (v.ndim - 1)))
    # (1 - w) * a + w * b is exactly a at w = 0 and exactly b at w = 1.
    res = (1.0 - w) * v[i] + w * v[i + 1]
    out[ok] = res[ok]
    return out, ok


def interpolate_angle(
    t_ns: np.ndarray, angle_rad: np.ndarray, t_query_ns: np.ndarray, max_gap_ns: int
) -> tuple[np.ndarray, np.ndarray]:
    """``interpolate`` for an angle ``(N,)`` in radians: through its unit vector, so that -179 and 179 degrees meet at 180."""
    a = np.asarray(angle_rad, dtype=np.float64)
    cs, ok = interpolate(t_ns, np.stack([np.cos(a), np.sin(a)], axis=1), t_query_ns, max_gap_ns)
    return np.arctan2(cs[:, 1], cs[:, 0]), ok
