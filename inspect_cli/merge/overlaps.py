"""Where stations overlap: sample points on each pair's common ground, and the residuals there.

An overlap of stations i and j is sampled at the cell centres of a lattice of the merged grid's cell
over the intersection of their extents, kept where both stations have data as placed (a regular subset
when there are more than ``MergeConfig.max_overlap_samples``). The residual at a point ``q`` is the
elevation difference of the corrected surfaces, ``z_i'(q) - z_j'(q)``; its variance, the two cells'
sigmas squared; its Jacobian, merge/surface.py's with the mean of the two stations' gradients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..io.dem import Grid
from .surface import StationSurface, jacobian, sample

ZERO = np.zeros(4)


@dataclass(frozen=True)
class Overlap:
    """The common ground of two stations."""

    i: int
    """0-based index of the first station."""
    j: int
    """0-based index of the second (i < j)."""
    q_xy: np.ndarray
    """(n, 2) sample points, site units."""
    spacing: float
    """Distance between neighbouring sample points, site units."""

    @property
    def area(self) -> float:
        """Area the samples stand for, site units squared."""
        return len(self.q_xy) * self.spacing**2


@dataclass(frozen=True)
class PairResiduals:
    """``z_i' - z_j'`` at the overlap's points where both stations have data under the corrections."""

    r: np.ndarray
    """(m,) residuals, site units."""
    var: np.ndarray
    """(m,) their variance from the cells' sigmas, site units squared."""
    jac_i: np.ndarray
    """(m, 4) d r / d theta_i."""
    jac_j: np.ndarray
    """(m, 4) d r / d theta_j (already with the minus sign of ``- z_j'``)."""


def find_overlaps(surfaces: list[StationSurface], cell: float, max_samples: int) -> list[Overlap]:
    """Every pair of stations with common ground, as placed; pairs are ordered (i < j)."""
    out = []
    for i, a in enumerate(surfaces):
        for j in range(i + 1, len(surfaces)):
            b = surfaces[j]
            x0, x1 = max(a.extent[0], b.extent[0]), min(a.extent[1], b.extent[1])
            y0, y1 = max(a.extent[2], b.extent[2]), min(a.extent[3], b.extent[3])
            if x1 - x0 < cell or y1 - y0 < cell:
                continue
            g = Grid.covering(x0, x1, y0, y1, cell)
            X, Y = g.centers()
            q = np.stack([X.ravel(), Y.ravel()], axis=1)
            ok = np.isfinite(residuals_at(q, a, b, ZERO, ZERO, keep_nan=True).r).reshape(g.shape)
            n = int(ok.sum())
            if n == 0:
                continue
            stride = max(1, math.ceil(math.sqrt(n / max_samples)))
            sub = np.zeros_like(ok)
            sub[::stride, ::stride] = True
            keep = (ok & sub).ravel()
            out.append(Overlap(i, j, q[keep], stride * cell))
    return out


def residuals_at(
    q_xy: np.ndarray,
    a: StationSurface,
    b: StationSurface,
    theta_a: np.ndarray,
    theta_b: np.ndarray,
    keep_nan: bool = False,
) -> PairResiduals:
    """Residuals ``z_a' - z_b'`` at ``q_xy`` ``(n, 2)``; only the points where both are finite unless ``keep_nan``."""
    sa, sb = sample(a, theta_a, q_xy), sample(b, theta_b, q_xy)
    r = sa.z - sb.z
    var = sa.sigma**2 + sb.sigma**2
    # One gradient for both: the two surfaces are the same ground, and their own gradients differ by
    # noise, which would make a common shift of both stations look observable.
    g = 0.5 * (sa.gradient + sb.gradient)
    ok = np.isfinite(r) & np.isfinite(var) & np.all(np.isfinite(g), 1)
    if keep_nan:
        r, la, lb = np.where(ok, r, np.nan), sa.lever, sb.lever
    else:
        r, var, g, la, lb = r[ok], var[ok], g[ok], sa.lever[ok], sb.lever[ok]
    return PairResiduals(r, var, jacobian(g, la), -jacobian(g, lb))


def residuals(o: Overlap, surfaces: list[StationSurface], theta: np.ndarray) -> PairResiduals:
    """Residuals of overlap ``o`` under the corrections ``theta`` ``(S, 4)``."""
    return residuals_at(o.q_xy, surfaces[o.i], surfaces[o.j], theta[o.i], theta[o.j])


def residual_stats(r: np.ndarray, metres_per_unit: float) -> dict:
    """Median and standard deviation of residuals (site units), cm; None for no residuals."""
    if len(r) == 0:
        return {"median_cm": None, "std_cm": None, "samples": 0}
    r = np.asarray(r) * metres_per_unit * 100.0
    return {"median_cm": float(np.median(r)), "std_cm": float(np.std(r)), "samples": int(len(r))}
