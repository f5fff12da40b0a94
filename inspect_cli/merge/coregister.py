"""Joint co-registration of the stations on their overlaps: least squares with the placements as priors.

Unknowns: per station ``theta_s = (dx, dy, dz, dyaw)`` (merge/correction.py). On every overlap the
residual ``r = z_i'(q) - z_j'(q)`` is linearised in both stations' corrections (merge/surface.py) and
the Gauss-Newton step minimises

    sum_q w_q (r_q + J_i d_i - J_j d_j)^2  +  sum_s theta_s^T P_s theta_s

with ``P_s`` the inverse of the station's stated placement variance (the prior: corrections are zero
as placed). The prior fixes the gauge: overlaps see only differences between stations, so a common
shift or turn of all of them is the prior's to decide. Each step resamples the stations with the
current corrections.

Weights: ``w_q = f h_q / (sigma_i^2 + sigma_j^2)``. ``f = min(1, (spacing / L)^2)`` counts the samples
within a correlation length ``L`` as one observation (DEM errors are correlated over patches; 10^4
independent cells would claim sub-millimetre corrections); ``h_q`` are Huber weights about the pair's
median. For the covariance each pair's information is divided by its variance factor (the weighted
mean squared normalised residual, when above 1), so overlaps that fit worse than their sigmas say
count for less.

Observability is judged per direction: in prior-whitened parameters ``phi = theta / sigma_prior`` the
data's normal matrix ``M = S H S`` has eigen-directions ``v`` with eigenvalues ``lambda``, the
information the overlaps give along ``v`` in units of the prior's. Directions below
``min_information_ratio`` are not observed (on flat ground the horizontal shifts and turns; on a plane
a shift along the gradient against a vertical one; always the common motion of all stations): the step
leaves them at the prior and their variance is the prior's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import MergeConfig
from .inputs import PARAMETERS
from .overlaps import Overlap, PairResiduals, residuals
from .surface import StationSurface

MIN_SAMPLES = 10
"""An overlap with fewer valid residuals than this adds nothing to a step."""


@dataclass(frozen=True)
class Coregistration:
    """The stations' corrections and what the overlaps could tell about them."""

    theta: np.ndarray
    """(S, 4) corrections dx, dy, dz (site units), dyaw (radians, counter-clockwise)."""
    covariance: np.ndarray
    """(4S, 4S) their covariance, in the same units, parameters ordered station by station."""
    prior_sigma: np.ndarray
    """(S, 4) the stated placement sigmas, the same units."""
    information_ratio: np.ndarray
    """(4S,) eigenvalues of the prior-whitened data normal matrix, ascending (0 where nothing is seen)."""
    directions: np.ndarray
    """(4S, 4S) its eigenvectors as columns, in prior-whitened parameters."""
    observed: np.ndarray
    """(4S,) whether each direction is observed (information ratio at least ``min_information_ratio``)."""
    variance_factor: tuple[float, ...]
    """Per overlap used, the weighted mean squared normalised residual at the end (1 = as the sigmas say)."""
    iterations: int
    """Gauss-Newton steps taken."""
    converged: bool
    """The last step moved no correction by more than ``tolerance`` of its prior sigma."""

    @property
    def sigma(self) -> np.ndarray:
        """(S, 4) 1-sigma of the corrections."""
        return np.sqrt(np.diag(self.covariance)).reshape(-1, 4)

    @property
    def unobserved_share(self) -> np.ndarray:
        """(S, 4) share of each parameter's prior variance that lies in unobserved directions (0..1)."""
        V = self.directions[:, ~self.observed]
        return np.sum(V**2, axis=1).reshape(-1, 4)

    def unobserved_directions(self, threshold: float = 0.2) -> list[dict]:
        """The unobserved directions: their information ratio and their main components (station, parameter)."""
        out = []
        for k in np.flatnonzero(~self.observed):
            v = self.directions[:, k]
            v = v * np.sign(v[np.argmax(np.abs(v))])
            main = np.flatnonzero(np.abs(v) >= threshold)
            out.append(
                {
                    "information_ratio": float(max(self.information_ratio[k], 0.0)),
                    "components": {
                        f"station {m // 4 + 1} {PARAMETERS[m % 4]}": round(float(v[m]), 3)
                        for m in main[np.argsort(-np.abs(v[main]))]
                    },
                }
            )
        return out


def _weights(res: PairResiduals, f: float, huber_k: float) -> tuple[np.ndarray, float]:
    """Weights of a pair's residuals and their variance factor."""
    t = res.r / np.sqrt(res.var)
    med = np.median(t)
    dev = np.abs(t - med)
    scale = max(1.0, 1.4826 * float(np.median(dev)))
    with np.errstate(divide="ignore"):
        h = np.minimum(1.0, huber_k * scale / dev)
    factor = float(np.sum(h * t**2) / np.sum(h))
    return f * h / res.var, factor


def normal_equations(
    overlaps: list[Overlap],
    surfaces: list[StationSurface],
    theta: np.ndarray,
    config: MergeConfig,
    correlation_length: float,
    scale_by_fit: bool = False,
) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """``H = J^T W J`` ``(4S, 4S)``, ``g = J^T W r`` ``(4S,)`` of the overlaps at ``theta`` ``(S, 4)``, and
    each overlap's variance factor; ``scale_by_fit`` divides each pair's share by it (when above 1)."""
    n = 4 * len(surfaces)
    H = np.zeros((n, n))
    g = np.zeros(n)
    factors = []
    for o in overlaps:
        res = residuals(o, surfaces, theta)
        if len(res.r) < MIN_SAMPLES:
            factors.append(float("nan"))
            continue
        w, factor = _weights(res, min(1.0, (o.spacing / correlation_length) ** 2), config.huber_k)
        factors.append(factor)
        if scale_by_fit:
            w = w / max(1.0, factor)
        i, j = slice(4 * o.i, 4 * o.i + 4), slice(4 * o.j, 4 * o.j + 4)
        wi, wj = res.jac_i * w[:, None], res.jac_j * w[:, None]
        H[i, i] += res.jac_i.T @ wi
        H[j, j] += res.jac_j.T @ wj
        H[i, j] += wi.T @ res.jac_j
        H[j, i] += wj.T @ res.jac_i
        g[i] += wi.T @ res.r
        g[j] += wj.T @ res.r
    return H, g, factors


def _eig(H: np.ndarray, sd: np.ndarray, min_ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lam, V = np.linalg.eigh(sd[:, None] * H * sd[None, :])
    return lam, V, lam >= min_ratio


def coregister(
    surfaces: list[StationSurface],
    overlaps: list[Overlap],
    prior_sigma: np.ndarray,
    config: MergeConfig,
    correlation_length: float,
) -> Coregistration:
    """Estimate every station's correction jointly from the overlaps (Gauss-Newton, see the module).

    Parameters
    ----------
    surfaces : the stations, as sampled (merge/surface.py).
    overlaps : the overlaps to use (large enough ones).
    prior_sigma : (S, 4) the stated placement sigmas, site units and radians.
    config : iterations, tolerance, Huber constant, observability threshold.
    correlation_length : ``L`` of the weights, site units.
    """
    S = len(surfaces)
    sd = np.asarray(prior_sigma, np.float64).ravel()
    phi = np.zeros(4 * S)
    converged, steps = False, 0
    while steps < config.iterations:
        steps += 1
        H, g, _ = normal_equations(overlaps, surfaces, (phi * sd).reshape(S, 4), config, correlation_length)
        lam, V, obs = _eig(H, sd, config.min_information_ratio)
        Vo = V[:, obs]
        rhs = -(sd * g + phi)
        new = Vo @ (Vo.T @ (phi + Vo @ ((Vo.T @ rhs) / (lam[obs] + 1.0))))
        step = float(np.max(np.abs(new - phi))) if len(phi) else 0.0
        phi = new
        if step < config.tolerance:
            converged = True
            break
    theta = (phi * sd).reshape(S, 4)
    H, _, factors = normal_equations(overlaps, surfaces, theta, config, correlation_length, scale_by_fit=True)
    lam, V, obs = _eig(H, sd, config.min_information_ratio)
    # Unobserved directions keep the prior: project what the steps left there (nothing, up to the
    # directions' turning between steps) and give them the prior's variance.
    phi = V[:, obs] @ (V[:, obs].T @ phi)
    d = np.where(obs, 1.0 / (np.maximum(lam, 0.0) + 1.0), 1.0)
    cov_phi = (V * d) @ V.T
    cov = sd[:, None] * cov_phi * sd[None, :]
    return Coregistration(
        (phi * sd).reshape(S, 4), cov, sd.reshape(S, 4), lam, V, obs, tuple(factors), steps, converged
    )
