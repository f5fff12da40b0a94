"""Dual-antenna headings that jump (issue 19's bad input): spikes and steps found in the series alone."""

from __future__ import annotations

import numpy as np
import pytest

from inspect_cli.gnss_heading import MIN_JUMP_DEG, heading_jumps


def sweep_headings(n: int = 300, seed: int = 0) -> np.ndarray:
    """A cabin swinging at 1 deg/s with a slow wobble, 10 Hz headings with 0.05 deg of white noise."""
    t = np.arange(n) / 10.0
    return 30.0 + t + 5.0 * np.sin(t / 5.0) + np.random.default_rng(seed).normal(0.0, 0.05, n)


@pytest.mark.parametrize("seed", range(5))
def test_a_clean_sweep_has_no_jumps(seed):
    j = heading_jumps(sweep_headings(seed=seed))
    assert not j.spikes.any() and j.steps.size == 0 and j.threshold_deg == MIN_JUMP_DEG


def test_spikes_are_found_where_they_are():
    h = sweep_headings()
    h[100] += 5.0
    h[200:202] -= 3.0
    j = heading_jumps(h)
    assert np.flatnonzero(j.spikes).tolist() == [100, 200, 201] and j.steps.size == 0


@pytest.mark.parametrize("jump", [1.5, 3.0, 180.0, -40.0])
def test_a_step_that_stays_is_found_with_its_size(jump):
    h = sweep_headings()
    h[150:] += jump
    h = (h + 180.0) % 360.0 - 180.0  # as a receiver writes them: wrapped
    j = heading_jumps(h)
    assert j.steps.tolist() == [149] and not j.spikes.any()
    # The size to the series' own noise over the window (0.05 deg) plus the swing's turn it hides in.
    assert j.step_deg[0] == pytest.approx(jump, abs=0.2)


def test_too_short_a_series_is_not_judged():
    j = heading_jumps(np.array([0.0, 10.0, 0.0]))
    assert not j.spikes.any() and j.steps.size == 0


def _fixes(h: np.ndarray):
    from pathlib import Path

    from inspect_cli.io.gnss import GnssFixes

    n = len(h)
    return GnssFixes(
        Path("gnss.csv"), np.arange(n) / 10.0, np.zeros((n, 3)), h, ("rtk_fixed",) * n, np.full((n, 3), 0.01),
        np.full(n, 0.05),
    )  # fmt: skip


def test_fixes_lose_the_spikes_or_every_heading_after_a_step():
    from inspect_cli.gnss_heading import without_heading_jumps

    h = sweep_headings()
    clean = _fixes(h)
    assert without_heading_jumps(clean) is clean
    spiky = h.copy()
    spiky[[50, 120]] += 6.0
    out = without_heading_jumps(_fixes(spiky))
    assert np.flatnonzero(np.isnan(out.heading_deg)).tolist() == [50, 120]
    assert np.isnan(out.sigma_heading_deg[[50, 120]]).all() and np.all(out.enh == 0)
    stepped = h.copy()
    stepped[200:] += 2.5
    out = without_heading_jumps(_fixes(stepped))
    assert np.isnan(out.heading_deg).all() and len(out) == len(h)


def test_a_gap_is_no_jump_and_the_ends_are_judged():
    # 5 deg/s at 10 Hz with three headings missing: 2 deg of turn between two epochs is the swing's, not a step.
    t = np.arange(200) / 10.0
    h = 5.0 * t + np.random.default_rng(1).normal(0.0, 0.05, t.size)
    keep = np.ones(t.size, bool)
    keep[[90, 91, 92]] = False
    j = heading_jumps(h[keep], t[keep])
    assert not j.spikes.any() and j.steps.size == 0
    # A bad first or last heading, and one next to the end: spikes, not a step that would drop them all.
    for bad in ([0], [199], [1], [198]):
        g = h.copy()
        g[bad] += 3.0
        j = heading_jumps(g, t)
        assert np.flatnonzero(j.spikes).tolist() == bad and j.steps.size == 0, bad
