"""The antenna's mount fitted with the vehicle's placement: lever arm x, y and heading offset from the sweep.

During a sweep the primary antenna draws an arc about the swing axis. Its radius, and its phase against the
dual-antenna headings, make the lever arm's x, y on the cabin observable; what the arc cannot separate the
vehicle's position and azimuth take up (:func:`placement_model.swing_null_directions`): a lever arm turned
about the swing axis with the azimuth turned back draws the same arc, and only the headings tell it apart,
through the heading offset. So the three are fitted together with the four placement numbers, each with a
prior (a pseudo-observation) at the rig's value and its stated sigma (:func:`mount_priors`): the heading
offset's prior (the drive's ~0.07 deg, the CAD 0.3 deg) is what pins the lever arm's tangential part. The
antenna's height is not seen by a swing (it trades 1:1 with the vehicle's) and stays the rig's.

Two errors that a fit of four numbers can ignore would read as a mount error here, so the fit models them:

- the swing readings' own error (2 deg per reading for the simulator's encoder) turns the modelled antenna
  by a different angle at every frame, which stretches or bends the arc: each frame's reading gets a
  correction with the reading sigma as its prior, and the headings see the cabin's turn frame by frame (the
  corrections' mean is the azimuth's, as without them: the survey's gauge cancels it as before);
- the fixes' slowly varying error (multipath, the corrections: placement.py's module docstring) is not white:
  over a sweep it drifts by ``bias x sqrt(sweep / GNSS_BIAS_PERIOD_S)`` and, on a short arc, that reads as a
  longer or shorter arc, i.e. as the radius. The fixes are weighted with that covariance (white part plus a
  random walk through the sweep, :func:`fix_noise`), so a short arc leaves the mount at its prior.

Checked against simulated tracks in tests/test_placement_mount.py; docs/calibration.md, "The observability
study".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .geometry import make_T, rot_z
from .gnss_white import slow_part
from .io.gnss import GnssFixes
from .placement_model import (
    CAD_HEADING_OFFSET_DEG,
    CAD_LEVER_ARM_M,
    FIT,
    MOUNT,
    PARAMETERS,
    Fixes,
    antenna,
    fix_jacobian,
    fix_residuals,
    index,
    residual_scatter,
    rotation,
    wrap_deg,
)

GNSS_BIAS_PERIOD_S = 300.0
"""Time over which a fix's slowly varying error grows to its stated bias part (a random walk): minutes, as
multipath and the reference station's corrections change (the simulator's ``gnss_bias_period_s``)."""


@dataclass(frozen=True)
class MountPriors:
    """The antenna mount's 1-sigma as the rig states it: the priors of :func:`fit_mount`.

    A sigma of 0 (the simulator's true rig) holds that parameter at the rig's value.
    """

    lever_x_m: float
    """The primary antenna's x on the cabin."""
    lever_y_m: float
    """Its y."""
    lever_z_m: float
    """Its height (never fitted: a swing cannot see it; the error budget takes it)."""
    heading_offset_deg: float
    """The baseline's direction about the cabin's z."""
    lever_source: str
    """Where the lever arm's sigmas come from: ``truth``, ``calibrated (tape)``, ``calibrated``, ``assumed CAD``."""
    heading_source: str
    """The same for the heading offset (``calibrated (drive)`` for `calibrate placement`'s drive)."""

    def sigma(self, name: str) -> float:
        """1-sigma of a lever arm component or the heading offset in the model's units (m, rad)."""
        if name == "heading_offset":
            return math.radians(self.heading_offset_deg)
        return {"lever_x": self.lever_x_m, "lever_y": self.lever_y_m, "lever_z": self.lever_z_m}[name]


def mount_priors(
    rig, lever_arm_m: float = CAD_LEVER_ARM_M, heading_offset_deg: float = CAD_HEADING_OFFSET_DEG
) -> MountPriors:
    """The rig's stated sigmas of ``T_cabin_gnss``: 0 for a true rig, its covariance when it has one (a left
    perturbation ``[w, rho]``: the heading offset is ``w_z``, the lever arm ``rho``), else the CAD figures.

    `calibrate placement` writes what it did not calibrate at the CAD sigma and names its sources in the
    transform's source (``drive+tape``): each part is labelled by the source that calibrated it.
    """
    tr = rig.transforms.get("T_cabin_gnss")
    if tr is not None and tr.source == "truth":
        return MountPriors(0.0, 0.0, 0.0, 0.0, "truth", "truth")
    if tr is None or tr.covariance is None:
        cad = "assumed CAD"
        return MountPriors(lever_arm_m, lever_arm_m, lever_arm_m, heading_offset_deg, cad, cad)
    s = np.sqrt(np.clip(np.diag(np.asarray(tr.covariance, np.float64)), 0, None))
    sources = set(tr.source.split("+"))
    lever = (
        "calibrated (tape)" if "tape" in sources else ("assumed CAD" if "drive" in sources else "calibrated")
    )
    head = (
        "calibrated (drive)" if "drive" in sources else ("assumed CAD" if "tape" in sources else "calibrated")
    )
    return MountPriors(float(s[3]), float(s[4]), float(s[5]), float(math.degrees(s[2])), lever, head)


def interp_weights(t_s: np.ndarray, t_at_s: np.ndarray) -> np.ndarray:
    """``(N, F)`` weights of ``N`` instants on ``F`` increasing frame times: ``np.interp`` as a matrix."""
    t = np.asarray(t_s, np.float64)
    tf = np.asarray(t_at_s, np.float64)
    j = np.clip(np.searchsorted(t, tf, "right") - 1, 0, len(t) - 2)
    u = np.clip((tf - t[j]) / (t[j + 1] - t[j]), 0.0, 1.0)
    W = np.zeros((len(tf), len(t)))
    W[np.arange(len(tf)), j] = 1 - u
    W[np.arange(len(tf)), j + 1] += u
    return W


KL_TERMS = 24
"""Terms of the random walk's Karhunen-Loeve expansion :func:`fix_noise` keeps: the rest is under 1 % of its
variance, all at frequencies the white part covers."""


@dataclass(frozen=True)
class FixNoise:
    """The fixes' error model of the mount fit: white per fix plus a slowly varying part through the sweep.

    Per axis (horizontal, height, heading) the covariance is ``D + F F'`` (``D`` the white part, ``F`` the slow
    part's columns: for positions the random walk's leading Karhunen-Loeve terms, for the headings one error
    common to the sweep, which no parameter takes up), and whitening is ``(I + U diag(g) U') D^-1/2`` with
    ``U S V' = D^-1/2 F`` and ``g = (1 + S^2)^-1/2 - 1``: O(N K) per column, no N x N factor.
    """

    inv_sqrt_white: tuple[np.ndarray, ...]
    """(N,) ``D^-1/2`` of the horizontal axes, of the height (1 / site units) and (H,) of the headings (1 / deg)."""
    U: tuple[np.ndarray, ...]
    """(N, K) the same three: left singular vectors of ``D^-1/2 F``."""
    g: tuple[np.ndarray, ...]
    """(K,) the same three: ``(1 + S^2)^-1/2 - 1``."""
    white_ratio: dict
    """``horizontal_m``, ``vertical_m``, ``heading_deg``: the white sigma over the stated one as :func:`fix_noise`
    took it (the residuals' scatter, also above 1; the headings' at least 0.3; NaN for a position component
    whose scatter was unknown: the stated sigma white and its random walk whole)."""


def _walk_basis(t_s: np.ndarray) -> np.ndarray:
    """``(N, K)`` Brownian motion of unit rate from the first instant: ``sum_k z_k phi_k(tau)``."""
    tau = np.asarray(t_s, np.float64) - float(np.min(t_s))
    span = max(float(tau.max()), 1e-9)
    k = np.arange(1, KL_TERMS + 1) - 0.5
    return np.sqrt(2 * span) * np.sin(np.outer(tau, k) * math.pi / span) / (k * math.pi)


def _woodbury(d: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``D^-1/2`` (as ``d``), ``U`` and ``g`` of :class:`FixNoise` for ``D + F F'``."""
    # The thin SVD of D^-1/2 F from its K x K Gram matrix (K is small; N x K SVDs are slow in BLAS).
    Psi = d[:, None] * F
    S2, V = np.linalg.eigh(Psi.T @ Psi)
    S2 = np.clip(S2, 0.0, None)
    keep = S2 > 1e-12 * max(float(S2.max()), 1e-300)
    U, S = (Psi @ V[:, keep]) / np.sqrt(S2[keep]), np.sqrt(S2[keep])
    return d, U, 1.0 / np.sqrt(1.0 + S**2) - 1.0


def _ratio(r) -> tuple[float, float]:
    """The white sigma's and the slow part's fractions of the stated sigma for a residual scatter ratio ``r``:
    white at the scatter (as large as it, also above the stated sigma: the model misses something the residuals
    show, e.g. the swing's path between two frames' readings), slow what is left of the stated sigma with the
    white part capped as :func:`gnss_white.slow_part` caps it (continuous in ``r``).

    Unknown (NaN): nothing is taken out, as :func:`placement.gnss_sigma_parts` takes nothing out of a stated
    sigma whose white part is not measured: the white part at the stated sigma (the fit of four's weights) and
    the random walk at the stated sigma whole (1, 1). All white (no walk) would let a short arc read the fixes'
    drift as the radius, which the walk is there to prevent; until issue 19's third review unknown was taken as
    ``r = 1``, above the cap (0.44 of the stated as walk), while this docstring said "all white"."""
    r = float(r)
    if not math.isfinite(r):
        return 1.0, 1.0
    r = max(r, 1e-3)
    return r, slow_part(1.0, r)


def fix_noise(
    use: GnssFixes,
    white_ratio: dict,
    period_s: float = GNSS_BIAS_PERIOD_S,
    heading_common_deg: float | None = None,
) -> FixNoise:
    """The fixes' error covariance per axis: ``(r s_i)^2`` white and ``(1 - r^2) s^2 (t - t_0) / period_s`` of
    random walk from the first fix (its start is the placement's offset), ``s_i`` the stated sigmas, ``s``
    their median and ``r`` the white ratio (the residuals' scatter over the stated sigma, also above 1; the
    slow part with ``r`` capped at 0.9, as gnss_sigma_parts caps the white part; NaN, unknown: ``r`` 1 and the
    walk at the stated sigma whole, as gnss_sigma_parts keeps an unmeasured one whole). Headings: white at their
    scatter (at least 0.3 of the stated sigma) and one error common to the sweep at ``heading_common_deg``,
    what of the stated sigma does not average (:func:`gnss_white.slow_part` of the headings' white part from
    their differences in time, as placement.py's azimuth sigma and the budget's heading link take it); None
    takes the median stated sigma whole."""
    phi = _walk_basis(use.t_s)
    parts, ratio = [], {}
    for key, cols in (("horizontal_m", [0, 1]), ("vertical_m", [2])):
        r, slow = _ratio(white_ratio[key])
        # Unknown stays unknown in the record, so that fit_answer rebuilds this model (r = 1 would give 0.44).
        ratio[key] = r if math.isfinite(float(white_ratio[key])) else float("nan")
        s_i = np.median(use.sigma_enh[:, cols], axis=1)
        F = phi * slow / math.sqrt(period_s) * float(np.median(s_i))
        parts.append(_woodbury(1.0 / (r * s_i), F))
    # Headings: their scatter about the fit as the white part, and an error common to the sweep. The scatter
    # cannot show a common error (the azimuth and the heading offset take it up), so its size is what of the
    # receiver's statement does not average: the stated sigma less the headings' white part measured from their
    # differences, as placement.py's azimuth sigma and the budget's heading link take it (the common error of
    # the simulator's headings is their bias walk, 0.05 deg of a stated 0.071). Until issue 19's second review
    # it was the stated sigma whole, which over-weighted the common error (0.071 deg for 0.05).
    has_h = np.isfinite(use.heading_deg)
    r = float(white_ratio.get("heading_deg", 1.0))
    ratio["heading_deg"] = r = max(r if math.isfinite(r) else 1.0, 0.3)
    s_h = np.asarray(use.sigma_heading_deg, np.float64)[has_h]
    if has_h.any():
        common = float(np.median(s_h)) if heading_common_deg is None else float(heading_common_deg)
        F = np.full((int(has_h.sum()), 1), common)
        parts.append(_woodbury(1.0 / (r * s_h), F))
    else:
        parts.append((np.zeros(0), np.zeros((0, 0)), np.zeros(0)))
    return FixNoise(*(tuple(p[i] for p in parts) for i in range(3)), ratio)


def whiten(rows: np.ndarray, f: Fixes, noise: FixNoise) -> np.ndarray:
    """Rows ordered and normalised as :func:`placement_model.fix_residuals` (``3 N`` positions fix by fix at
    the stated sigma, then the headings), ``(rows,)`` or ``(rows, P)``, whitened with ``noise``."""
    R = np.asarray(rows, np.float64)
    one = R.ndim == 1
    R = R.reshape(len(R), -1)
    n = len(f.sigma_enh)
    pos = R[: 3 * n].reshape(n, 3, -1) * f.sigma_enh[:, :, None]  # back to site units
    s_h = np.asarray(f.sigma_heading_deg, np.float64)
    head = R[3 * n :] * s_h[np.isfinite(s_h)][:, None]  # back to degrees

    def w(j, y):
        y = noise.inv_sqrt_white[j][:, None] * y
        U = noise.U[j]
        return y + U @ (noise.g[j][:, None] * (U.T @ y))

    out = np.empty_like(pos)
    for a, j in ((0, 0), (1, 0), (2, 1)):
        out[:, a] = w(j, pos[:, a])
    W = np.r_[out.reshape(3 * n, -1), w(2, head) if len(head) else head]
    return W[:, 0] if one else W


def white_ratios(theta: np.ndarray, f: Fixes, enh: np.ndarray, heading_deg: np.ndarray) -> dict:
    """The residuals' scatter about ``theta`` over the stated sigmas: ``horizontal_m`` (radial), ``vertical_m``
    and ``heading_deg`` (:func:`placement_model.residual_scatter`; the headings' scatter)."""
    white = residual_scatter(theta, f, enh)
    k = f.units_per_m
    out = {
        "horizontal_m": white["horizontal_m"] / (float(np.median(f.sigma_enh[:, :2])) / k),
        "vertical_m": white["vertical_m"] / (float(np.median(f.sigma_enh[:, 2])) / k),
    }
    has_h = np.isfinite(f.sigma_heading_deg)
    if has_h.any():
        _, az = antenna(theta, f)
        scatter = float(np.sqrt(np.mean(wrap_deg(az - heading_deg)[has_h] ** 2)))
        out["heading_deg"] = scatter / float(np.median(f.sigma_heading_deg[has_h]))
    return out


def joint_design(
    theta: np.ndarray, f: Fixes, noise: FixNoise, free, W_frames: np.ndarray | None
) -> np.ndarray:
    """The mount fit's whitened Jacobian ``(rows, 4 + len(free) + F)``: columns the four placement numbers,
    the mount parameters ``free`` (indices in :data:`placement_model.PARAMETERS`) and, with ``W_frames``
    (:func:`interp_weights` of the fixes on the frames), each frame's swing reading."""
    J = fix_jacobian(theta, f)
    cols = J[:, [*FIT, *free]]
    if W_frames is not None:
        has_h = np.isfinite(f.sigma_heading_deg)
        row_fix = np.r_[np.repeat(np.arange(len(f.sigma_enh)), 3), np.flatnonzero(has_h)]
        cols = np.c_[cols, J[:, index("swing_offset")][:, None] * W_frames[row_fix]]
    return whiten(cols, f, noise)


@dataclass(frozen=True)
class MountFit:
    """What :func:`fit_mount` found."""

    priors: MountPriors
    """The priors it was given."""
    free: tuple[int, ...]
    """The mount parameters it fitted (indices in :data:`placement_model.PARAMETERS`); empty: all held."""
    theta: np.ndarray
    """(11,) the solution (placement_model's parameter vector)."""
    theta_rig: np.ndarray
    """(11,) where it started: the fit of four with the rig's mount."""
    T_site_vehicle: np.ndarray
    """4x4, the fitted placement."""
    T_cabin_gnss: np.ndarray
    """4x4, the fitted mount (the rig's with its lever arm's x, y and heading offset changed)."""
    T_cabin_gnss_rig: np.ndarray
    """4x4, the rig's."""
    posterior: np.ndarray
    """(len(free), len(free)) covariance of the fitted mount parameters (m, rad)."""
    cov_fixes: np.ndarray
    """(4, 4) the fixes' share of the four placement numbers' covariance (site units, rad), widened by the
    a-posteriori variance factor as the fit of four does."""
    swing_correction_rad: np.ndarray
    """(N,) the readings' correction at each fix (zeros without ``swing_sigma_deg``)."""
    swing_sigma_deg: float
    """The readings' prior sigma used (0: the readings taken as exact)."""
    noise: FixNoise | None
    """The fixes' error model (None when nothing was fitted)."""
    residual_rms: dict
    """As ``Placement.residual_rms``."""
    heading_common_deg: float | None = None
    """The headings' error common to the sweep in ``noise`` (:func:`fix_noise`; None: their stated sigma)."""

    def record(self) -> dict:
        """``Placement.mount``: per parameter its rig value, fitted value, prior and posterior sigma."""

        def heading_deg(T):
            return math.degrees(math.atan2(T[1, 0], T[0, 0]))

        Tr = self.T_cabin_gnss_rig
        out: dict = {"fitted": [PARAMETERS[i] for i in self.free]}
        for i, key, v0, v1 in (
            (MOUNT[0], "lever_x_m", Tr[0, 3], self.T_cabin_gnss[0, 3]),
            (MOUNT[1], "lever_y_m", Tr[1, 3], self.T_cabin_gnss[1, 3]),
            (MOUNT[2], "heading_offset_deg", heading_deg(Tr), heading_deg(self.T_cabin_gnss)),
        ):
            prior = self.priors.sigma(PARAMETERS[i])
            j = self.free.index(i) if i in self.free else None
            post = prior if j is None else math.sqrt(self.posterior[j, j])
            if key.endswith("_deg"):
                prior, post = math.degrees(prior), math.degrees(post)
            out[key] = {
                "rig": float(v0),
                "fitted": float(v1),
                "prior_sigma": float(prior),
                "sigma": float(post),
            }
        out["T_cabin_gnss"] = np.asarray(self.T_cabin_gnss, np.float64).copy()
        out["swing_sigma_deg"] = float(self.swing_sigma_deg)
        out["swing_correction_rms_deg"] = float(np.degrees(np.sqrt(np.mean(self.swing_correction_rad**2))))
        out["white_ratio"] = {} if self.noise is None else dict(self.noise.white_ratio)
        out["bias_period_s"] = GNSS_BIAS_PERIOD_S
        out["heading_common_deg"] = self.heading_common_deg
        return out


def free_parameters(priors: MountPriors, has_headings: bool) -> tuple[int, ...]:
    """The mount parameters a fit with ``priors`` estimates: those with a sigma above 0, and none without
    headings (then nothing tells the arc's phase from the azimuth, nor a reading's error from the arc: the
    mount is held, as the fit of four holds it)."""
    if not has_headings:
        return ()
    return tuple(i for i in MOUNT if priors.sigma(PARAMETERS[i]) > 0)


def prior_information(priors: MountPriors, free, frames: int, swing_sigma_deg: float) -> np.ndarray:
    """Diagonal ``(4 + len(free) + frames,)`` of the priors' information on :func:`joint_design`'s columns."""
    s = [priors.sigma(PARAMETERS[i]) for i in free]
    return np.r_[
        np.zeros(len(FIT)), np.asarray(s) ** -2.0, np.full(frames, math.radians(swing_sigma_deg) ** -2.0)
    ]


def fit_mount(
    use: GnssFixes,
    t_s: np.ndarray,
    swing_deg: np.ndarray,
    theta_rig: np.ndarray,
    T_cabin_gnss: np.ndarray,
    units_per_m: float,
    priors: MountPriors,
    swing_sigma_deg: float,
    sigma_parts: dict,
) -> MountFit:
    """Fit the four placement numbers with the mount's lever arm x, y and heading offset (module docstring).

    Parameters
    ----------
    use : the fixes the fit of four used (RTK, inside the sweep).
    t_s, swing_deg : the frames' times and swing readings (unwrapped, without the offset), deg.
    theta_rig : (11,) the fit of four's solution with the rig's mount (:func:`placement_model.theta_of`).
    T_cabin_gnss : 4x4, the rig's mount.
    units_per_m : site units per metre.
    priors : the mount's sigmas (:func:`mount_priors`).
    swing_sigma_deg : 1-sigma of one swing reading (0: the readings taken as exact).
    sigma_parts : the fit of four's ``stated`` sigmas and its residual scatter as ``white``
        (:func:`placement_model.residual_scatter`, ``horizontal_m`` and ``vertical_m`` each): the fixes'
        first weights. The residuals, not the fixes' own white noise (:func:`placement.gnss_sigma_parts`), as
        the model's misfit (the readings' between frames) is noise to this fit too. An optional ``common``
        ``{"heading_deg": ...}`` is the headings' error common to the sweep (:func:`fix_noise`; absent: their
        stated sigma whole).
    """
    from scipy.optimize import least_squares

    has_h = np.isfinite(use.heading_deg)
    free = free_parameters(priors, bool(has_h.any()))
    f0 = Fixes(
        np.radians(np.interp(use.t_s, t_s, swing_deg)),
        np.zeros(len(use)),
        use.sigma_enh,
        np.where(has_h, use.sigma_heading_deg, np.nan),
        units_per_m,
    )
    T_rig = make_T(rotation(theta_rig), theta_rig[:3])
    T_cg_rig = np.asarray(T_cabin_gnss, np.float64)
    if not free:
        z = np.zeros((0, 0))
        return MountFit(
            priors,
            (),
            theta_rig,
            theta_rig,
            T_rig,
            T_cg_rig,
            T_cg_rig,
            z,
            z,
            np.zeros(len(use)),
            0.0,
            None,
            {},
        )
    ns = len(t_s) if swing_sigma_deg > 0 else 0
    W = interp_weights(t_s, use.t_s) if ns else None
    stated = sigma_parts["stated"]
    # The fit of four's heading residuals hold the readings' noise: the headings start as all white.
    ratio = {k: sigma_parts["white"][k] / stated[k] for k in stated}
    cols = [*FIT, *free]
    info_prior = prior_information(priors, free, ns, swing_sigma_deg)
    s_prior = 1.0 / np.sqrt(info_prior[len(FIT) :])

    common_h = sigma_parts.get("common", {}).get("heading_deg")
    noise = fix_noise(use, ratio, heading_common_deg=common_h)

    def unpack(y):
        theta = np.array(theta_rig, np.float64, copy=True)
        theta[cols] += y[: len(cols)]
        ds = W @ y[len(cols) :] if ns else np.zeros(len(use))
        return theta, replace(f0, swing_reading_rad=f0.swing_reading_rad + ds), ds

    def res(y):
        theta, f, _ = unpack(y)
        r = whiten(fix_residuals(theta, f, use.enh, use.heading_deg), f, noise)
        return np.r_[r, y[len(FIT) :] / s_prior]

    scale = np.r_[
        np.full(3, 1e-2 * units_per_m),
        1e-3,
        [1e-3 if PARAMETERS[i] == "heading_offset" else 1e-2 for i in free],
        np.full(ns, 1e-2),
    ]
    prior_rows = np.c_[np.zeros((len(s_prior), len(FIT))), np.diag(1.0 / s_prior)]

    def jac(y):
        theta, f, _ = unpack(y)
        return np.r_[joint_design(theta, f, noise, free, W), prior_rows]

    # Twice: the fit of four's residuals also hold the held mount's error (a radius off by 2 cm scatters
    # radially), so the white part is measured again about the first solution.
    y = np.zeros(len(scale))
    theta, f, ds = unpack(y)
    for again in (False, True):
        if again:
            noise = fix_noise(
                use, white_ratios(theta, f, use.enh, use.heading_deg), heading_common_deg=common_h
            )
        sol = least_squares(res, y, jac=jac, method="lm", x_scale=scale)
        y = sol.x
        theta, f, ds = unpack(y)
    D = joint_design(theta, f, noise, free, W)
    info = D.T @ D
    Ai = np.linalg.inv(info + np.diag(info_prior))
    # The a-posteriori factor of the fit of four, on the whitened fixes alone.
    dof = max(1, D.shape[0] - D.shape[1])
    factor = max(1.0, float(np.sum(sol.fun[: D.shape[0]] ** 2)) / dof)
    nm = len(free)
    p, az = antenna(theta, f)
    d = (p - use.enh) / units_per_m
    rms = {
        "horizontal_m": float(np.sqrt(np.mean(np.sum(d[:, :2] ** 2, 1)))),
        "vertical_m": float(np.sqrt(np.mean(d[:, 2] ** 2))),
        "heading_deg": float(np.sqrt(np.mean(wrap_deg(az - use.heading_deg)[has_h] ** 2)))
        if has_h.any()
        else float("nan"),
    }
    return MountFit(
        priors,
        free,
        theta,
        np.asarray(theta_rig, np.float64),
        make_T(rotation(theta), theta[:3]),
        make_T(rot_z(theta[9] - theta_rig[9]) @ T_cg_rig[:3, :3], theta[6:9]),
        T_cg_rig,
        Ai[len(FIT) : len(FIT) + nm, len(FIT) : len(FIT) + nm],
        (Ai @ info @ Ai)[: len(FIT), : len(FIT)] * factor,
        ds,
        float(swing_sigma_deg) if ns else 0.0,
        noise,
        rms,
        common_h,
    )


@dataclass(frozen=True)
class FitAnswer:
    """A placement fit linearised at its solution as it was solved: how its four numbers (dE, dN, dH site units,
    dyaw rad) answer a change of its residual rows (:func:`placement_model.fix_residuals`' order, at the stated
    sigmas) or of what it estimated with a prior. The error budget's GNSS links and placement.py's azimuth sigma
    both take it (:func:`fit_answer`)."""

    J: np.ndarray
    """(rows, 11) :func:`placement_model.fix_jacobian` at the solution."""
    S: np.ndarray
    """(4, rows) the fit's answer per unit change of a residual row, whitened with ``noise`` for the mount fit."""
    noise: FixNoise | None
    """The mount fit's error model of the fixes (None: the fit of four, its rows at the stated sigmas)."""
    Ai: np.ndarray | None
    """The mount fit's inverse normal matrix, its priors' information ``P`` on the diagonal (None: the fit of four)."""
    P: np.ndarray | None
    """(columns,) that information on :func:`joint_design`'s columns."""

    def through_fixes(self, cols: np.ndarray, f: Fixes) -> np.ndarray:
        """The fit's answer ``(4,)`` or ``(4, P)`` to a change ``cols`` of its residual rows."""
        return self.S @ (cols if self.noise is None else whiten(cols, f, self.noise))

    def through_prior(self, c: int) -> np.ndarray:
        """The mount fit's answer ``(4,)`` to a unit error of the prior of its column ``c``."""
        return self.Ai[: len(FIT), c] * self.P[c]

    def each_heading(self, col: np.ndarray, f: Fixes) -> np.ndarray:
        """``(4, H)``: the answer to a change of each heading row alone by its entry of ``col`` (rows,): a
        diagonal block, never an (rows x headings) matrix (20 Hz over 5 min: 3.7 GB)."""
        n3 = 3 * len(f.sigma_enh)
        Sh = self.S[:, n3:]
        if self.noise is None:
            return Sh * col[n3:]
        # through_fixes of that diagonal block, by whiten's structure (D^-1/2, then I + U diag(g) U').
        s_h = np.asarray(f.sigma_heading_deg, np.float64)
        dv = self.noise.inv_sqrt_white[2] * col[n3:] * s_h[np.isfinite(s_h)]
        U, g = self.noise.U[2], self.noise.g[2]
        return Sh * dv + ((Sh @ U) * g) @ (U.T * dv)


def fit_answer(use: GnssFixes, f: Fixes, theta: np.ndarray, t_s: np.ndarray, mount: dict) -> FitAnswer:
    """The placement fit linearised at ``theta`` as it was solved: the fit of four (``mount`` empty or with
    nothing ``fitted``: its rows at the stated sigmas), or the mount fit of ``mount`` (``Placement.mount``,
    :meth:`MountFit.record`: the fixes whitened with its error model, the mount and each frame's reading with
    their priors, at the frames' times ``t_s``).

    Parameters
    ----------
    use : the fixes the fit used (:func:`placement.fitted_fixes`).
    f : the same as :class:`placement_model.Fixes` (swing readings at each fix, without the offset).
    theta : (11,) the solution (:func:`placement_model.theta_of` of the placement and the mount it took).
    t_s : the frames' times, s.
    mount : ``Placement.mount`` (empty: the mount held).
    """
    J = fix_jacobian(theta, f)
    free = [index(n) for n in mount.get("fitted", ())]
    if not free:
        Jx = J[:, list(FIT)]
        return FitAnswer(J, -np.linalg.solve(Jx.T @ Jx, Jx.T), None, None, None)
    noise = fix_noise(use, mount["white_ratio"], mount["bias_period_s"], mount.get("heading_common_deg"))
    s_sw = float(mount["swing_sigma_deg"])
    t = np.asarray(t_s, np.float64)
    D = joint_design(theta, f, noise, free, interp_weights(t, use.t_s) if s_sw > 0 else None)
    key = {"lever_x": "lever_x_m", "lever_y": "lever_y_m", "heading_offset": "heading_offset_deg"}
    prior = [
        (math.radians if PARAMETERS[i] == "heading_offset" else float)(
            mount[key[PARAMETERS[i]]]["prior_sigma"]
        )
        for i in free
    ]
    P = np.r_[
        np.zeros(len(FIT)),
        np.asarray(prior, np.float64) ** -2.0,
        np.full(len(t) if s_sw > 0 else 0, math.radians(s_sw) ** -2.0 if s_sw > 0 else 0.0),
    ]
    Ai = np.linalg.inv(D.T @ D + np.diag(P))
    return FitAnswer(J, -(Ai[: len(FIT)] @ D.T), noise, Ai, P)
