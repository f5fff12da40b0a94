"""Dual-antenna headings that jump: spikes and steps in a sweep's heading series, found before any fit.

While the machine stands and the cabin swings, the baseline's grid azimuth turns smoothly with the swing;
its own noise is hundredths of a degree. Two faults break that, and a least-squares placement would
take either into its azimuth without a word:

- a *spike*: a few epochs off and back (a multipath burst, an epoch solved on a wrong baseline);
- a *step*: the heading moves by degrees and stays there (the receiver re-solved the baseline's
  ambiguity to another integer, or flipped it by 180 deg), with no step in the swing.

Both are found in the heading series alone, so that the swing readings' own noise (2 deg per reading
with the simulator's encoder) does not hide them: the epoch-to-epoch changes of a smooth turn follow
their running median over ``WINDOW`` epochs (the swing's rate); a change beyond it by more than
``THRESHOLD_SIGMAS`` robust sigmas (and never less than ``MIN_JUMP_DEG``) is a jump, and two of opposite
sign close together that cancel are a spike (off and back), one alone a step.

What the placement does with them (placement.py): spikes are left out, a step leaves every heading of
the sweep out (which side of it is right cannot be told), and the fit places the vehicle by the arc of
the positions alone; each is said in a warning.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

WINDOW = 9
"""Epochs of the running median (odd): up to four neighbouring bad epochs are a spike, not a step."""
THRESHOLD_SIGMAS = 8.0
MIN_JUMP_DEG = 1.0
"""Smaller jumps are within what the headings' stated sigma (0.05-0.1 deg) and the swing's turn allow."""


@dataclass(frozen=True)
class HeadingJumps:
    """The spikes and steps of one heading series."""

    spikes: np.ndarray
    """(N,) bool: epochs off and back again (or the first or last few off)."""
    steps: np.ndarray
    """(K,) indices ``i`` where the heading steps between epochs ``i`` and ``i + 1``."""
    step_deg: np.ndarray
    """(K,) the size of each step, deg."""
    threshold_deg: float
    """What was taken as a jump."""


def heading_jumps(heading_deg: np.ndarray, t_s: np.ndarray | None = None) -> HeadingJumps:
    """Spikes and steps in ``heading_deg`` (N,), a sweep's headings in time order (NaN-free) at ``t_s``
    (N,; None: evenly spaced).

    In the epoch-to-epoch changes a jump stands out of the swing's turn over the same time (the running
    median of the rate, times the interval, so that a gap of missing headings is no jump): a step is one
    such change, a spike two of opposite sign within ``WINDOW // 2`` epochs that cancel (off, then back).
    An unpaired jump within ``WINDOW // 2`` epochs of either end is a spike of the short side (the first
    or last few headings off). A series shorter than ``WINDOW`` has too few neighbours to judge: nothing is
    found."""
    from scipy.ndimage import median_filter

    h = np.degrees(np.unwrap(np.radians(np.asarray(heading_deg, np.float64))))
    n = len(h)
    spikes = np.zeros(n, bool)
    if n < WINDOW:
        return HeadingJumps(spikes, np.zeros(0, int), np.zeros(0), float("nan"))
    dt = np.diff(np.arange(n, dtype=np.float64) if t_s is None else np.asarray(t_s, np.float64))
    dt = np.maximum(dt, 1e-9)
    rate = np.diff(h) / dt
    # "mirror" leaves an end value once in its own window, so that a bad first or last one stands out.
    e = (rate - median_filter(rate, WINDOW, mode="mirror")) * dt
    sigma = 1.4826 * float(np.median(np.abs(e - np.median(e))))
    thr = max(MIN_JUMP_DEG, THRESHOLD_SIGMAS * sigma)
    big = np.flatnonzero(np.abs(e) > thr)
    steps, sizes, paired = [], [], set()
    for k in big.tolist():  # the few jumps found, not the epochs
        if k in paired:
            continue
        back = [
            m
            for m in big.tolist()
            if k < m <= k + WINDOW // 2
            and m not in paired
            and np.sign(e[m]) != np.sign(e[k])
            and abs(e[k] + e[m]) < thr
        ]
        if back:
            paired.update((k, back[0]))
            spikes[k + 1 : back[0] + 1] = True
        elif k < WINDOW // 2:
            spikes[: k + 1] = True
        elif k >= len(e) - WINDOW // 2:
            spikes[k + 1 :] = True
        else:
            steps.append(k)
            sizes.append(float(e[k]))
    return HeadingJumps(spikes, np.array(steps, int), np.array(sizes), thr)


def without_heading_jumps(fixes, warn: bool = True):
    """``fixes`` (``io.gnss.GnssFixes``, one sweep's) with the headings of spikes left out, or every heading
    left out when the series steps; a warning naming the file says which and how much (``warn`` False: the
    same fixes, silently, for a second reader of what the fit already said).

    The positions are kept: a spike or a step of the heading says nothing of where the antenna was."""
    from dataclasses import replace

    has = np.isfinite(fixes.heading_deg)
    if has.sum() < WINDOW:
        return fixes
    order = np.argsort(fixes.t_s[has], kind="stable")
    idx = np.flatnonzero(has)[order]
    j = heading_jumps(fixes.heading_deg[idx], fixes.t_s[idx])
    drop = np.zeros(len(fixes.heading_deg), bool)
    say = log.warning if warn else log.debug
    if j.steps.size:
        k = int(j.steps[0])
        say(
            "%s: the heading steps by %+.2f deg between t = %.2f and %.2f s and stays there (%d step(s) beyond "
            "%.1f deg; the swing shows none): the receiver re-solved its baseline, and which side is right "
            "cannot be told; every heading of the sweep is left out and the placement's azimuth comes from "
            "the positions' arc",
            fixes.path,
            float(j.step_deg[0]),
            float(fixes.t_s[idx[k]]),
            float(fixes.t_s[idx[k + 1]]),
            int(j.steps.size),
            j.threshold_deg,
        )
        drop[idx] = True
    elif j.spikes.any():
        say(
            "%s: %d heading(s) jump off their neighbours by more than %.1f deg and back (at t = %s s): left out",
            fixes.path,
            int(j.spikes.sum()),
            j.threshold_deg,
            ", ".join(f"{v:.2f}" for v in fixes.t_s[idx[j.spikes]][:5])
            + (" ..." if j.spikes.sum() > 5 else ""),
        )
        drop[idx[j.spikes]] = True
    if not drop.any():
        return fixes
    return replace(
        fixes,
        heading_deg=np.where(drop, np.nan, fixes.heading_deg),
        sigma_heading_deg=np.where(drop, np.nan, fixes.sigma_heading_deg),
    )
