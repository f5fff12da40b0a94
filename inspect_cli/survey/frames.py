"""Which frames the survey uses: one every few degrees of swing travel, the motion-blurred ones replaced.

The travel comes from the swing readings smoothed in time (``swing_travel_deg``); the frames at its
marks are decoded once (``sweep.decode``) and scored by the variance of their Laplacian against the
running median of the sweep (``blur_score``, ``running_median``), so that texture changing along the
sweep is not taken for blur.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import DegenerateCaptureError
from .config import SurveyConfig
from .sweep import Images, Sweep, decode


def swing_travel_deg(readings_deg: np.ndarray, t_s: np.ndarray, sigma_deg: float = 2.0) -> np.ndarray:
    """Swing travelled up to each frame (degrees, 0 at the first), from the readings smoothed in time.

    The encoder's ``sigma_deg`` (2 deg) per reading is far more than the swing between frames (0.4
    deg), so the readings are smoothed by a polynomial in time before the travel is summed: the
    lowest degree (1 to 5: an eased start and stop, a reversal) whose residual RMS is within 1.25
    times the encoder's noise.
    """
    s = np.asarray(readings_deg, float)[:, 0]
    F = len(s)
    if F < 2:
        return np.zeros(F)
    t = np.asarray(t_s, float)
    if np.ptp(t) <= 0:
        return np.r_[0.0, np.cumsum(np.abs(np.diff(np.linspace(s[0], s[-1], F))))]
    # The lowest degree that explains the readings down to their noise: a higher one would follow
    # the noise and add its wiggles to the travel (on 20 frames, degree 5 chose 13 frames, not 8).
    for deg in range(1, min(5, F - 2) + 1):
        fit = np.polynomial.Polynomial.fit(t, s, deg)
        if np.sqrt(np.mean((s - fit(t)) ** 2)) <= 1.25 * sigma_deg:
            break
    return np.r_[0.0, np.cumsum(np.abs(np.diff(fit(t))))]


def frames_at_marks(travel_deg: np.ndarray, step_deg: float, end_guard_deg: float) -> np.ndarray:
    """The first frame at or past every ``step_deg`` of swing travel, the last frame, and the end guards.

    ``travel_deg`` is each frame's travel (``swing_travel_deg``). A mark within half a step of the
    end is left out, and the first frames at least ``end_guard_deg`` in from either end are added
    (none when 0). A sweep too short for three frames of its own keeps three, evenly spaced.

    Returns
    -------
    (n,) sorted frame indices.
    """
    travel = np.asarray(travel_deg, float)
    F = len(travel)
    marks = np.arange(0.0, travel[-1], step_deg)
    # a mark within half a step of the end would add a frame with almost no baseline to the last
    marks = marks[marks <= travel[-1] - 0.5 * step_deg]
    g = end_guard_deg
    if g > 0 and travel[-1] > 2 * g:
        marks = np.r_[marks, g, travel[-1] - g]
    chosen = np.unique(np.r_[np.searchsorted(travel, marks).clip(0, F - 1), F - 1])
    if len(chosen) < 3:  # a short sweep keeps at least three frames of its own
        chosen = np.unique(np.round(np.linspace(0, F - 1, min(3, F))).astype(np.int64))
    return chosen


def blur_score(img: np.ndarray, level: int = 1) -> float:
    """Variance of the Laplacian at pyramid ``level``: drops sharply in a motion-blurred frame.

    Taken below full resolution because there the sensor noise, which blur does not remove (it is
    added after the exposure), dominates the Laplacian.
    """
    for _ in range(level):
        img = cv2.pyrDown(img)
    return float(cv2.Laplacian(img, cv2.CV_32F).var())


def running_median(x: np.ndarray, k: int) -> np.ndarray:
    """Median of each ``k`` consecutive values of ``x`` centred on it, the edge values repeated.

    Of an even window the upper middle value, as ``scipy.ndimage.median_filter(x, k, mode="nearest")``
    (without importing scipy.ndimage: 0.05 s).
    """
    win = np.lib.stride_tricks.sliding_window_view(np.pad(x, (k // 2, k - 1 - k // 2), mode="edge"), k)
    return np.partition(win, k // 2, axis=1)[:, k // 2]


def select_frames(
    sweep: Sweep, level: int, config: SurveyConfig, travel_deg: np.ndarray | None = None
) -> tuple[Images, np.ndarray, np.ndarray, int]:
    """Decode the frames the survey uses and drop the motion-blurred ones.

    A frame at every ``config.frame_step_deg`` of swing travel (``frames_at_marks``; every frame
    when 0) is decoded and scored (``blur_score`` against ``config.blur_ratio`` times the
    ``running_median`` of the frames chosen, 15 of them). A blurred frame is replaced by its
    nearest neighbour within half the gap to the next chosen frames that is sharp by the same
    measure.

    Parameters
    ----------
    sweep : the sweep (``load_sweep``).
    level : pyramid level of the images kept (``Images.level``).
    config : ``frame_step_deg``, ``end_guard_deg``, ``blur_ratio`` and ``threads`` are used.
    travel_deg : ``swing_travel_deg`` of the sweep when the caller has it already.

    Returns
    -------
    images (``images.unreadable``: the frames whose files could not be decoded, skipped), kept (sorted
    frame indices in use), blurred (every frame examined and found blurred), examined (how many frames
    were decoded and scored).
    """
    F = len(sweep)
    if config.frame_step_deg <= 0:
        chosen = np.arange(F)
    else:
        travel = (
            swing_travel_deg(sweep.readings_deg, sweep.timestamps_s) if travel_deg is None else travel_deg
        )
        chosen = frames_at_marks(travel, config.frame_step_deg, config.end_guard_deg)
    images = decode(sweep, chosen, level, config.threads)
    blur_level = max(0, 1 - level)
    # An unreadable frame (a truncated file) is skipped like a blurred one and replaced the same way;
    # its score is the readable frames' median for the running median, and it never passes.
    readable = np.array([int(k) not in images.unreadable for k in chosen])
    if not readable.any():
        raise DegenerateCaptureError(
            f"{sweep.frames_csv}: none of the {len(chosen)} chosen frames can be decoded"
        )
    raw = np.array(
        [
            blur_score(images.left[int(k)], blur_level) if ok else np.nan
            for k, ok in zip(chosen, readable, strict=True)
        ]
    )
    scores = np.where(readable, raw, np.nanmedian(raw))
    need = config.blur_ratio * running_median(scores, min(15, len(scores)))
    bad = ~readable | (scores < need)
    kept = set(chosen[~bad].tolist())
    blurred = set(chosen[bad & readable].tolist())
    examined = len(chosen)
    taken = set(chosen.tolist())
    # Half the gap to the nearer chosen neighbour: how far a replacement may be.
    gap = np.minimum(np.diff(np.r_[-F, chosen]), np.diff(np.r_[chosen, 2 * F]))
    for k, thr, half in zip(chosen[bad], need[bad], gap[bad] // 2, strict=True):
        for c in (int(k) + d for a in range(1, int(half) + 1) for d in (a, -a)):
            if not 0 <= c < F or c in taken:
                continue
            taken.add(c)
            extra = decode(sweep, np.array([c]), level, 1)
            examined += 1
            if c in extra.unreadable:
                images.unreadable[c] = extra.unreadable[c]
                continue
            if blur_score(extra.left[c], blur_level) >= thr:
                images.left[c], images.right[c] = extra.left[c], extra.right[c]
                kept.add(c)
                break
            blurred.add(c)
    for k in blurred:
        images.left.pop(k, None)
        images.right.pop(k, None)
    return images, np.array(sorted(kept), np.int64), np.array(sorted(blurred), np.int64), examined
