"""Control points: a survey's placement adjusted to a few points measured on the ground (rover, total station).

A site engineer checks a machine survey against points measured independently. Their heights, against
the survey's DEM at the same easting and northing, fit a small rigid correction of the placement by
weighted least squares (docs/survey.md, "Control points"):

    r_i  = z_ctrl_i - z_dem(p_i)                               residual before, per point
    dz_i = t_z + (omega x q_i)_z - g_i . (t_xy + (omega x q_i)_xy)  q_i = p_i - c, g_i the DEM gradient

for a rigid small motion ``(t, omega)`` of the surface about the centroid ``c`` of the DEM's cells.
``t_z`` is always fitted; the two tilts ``omega_x``, ``omega_y`` with it where the points show them (a
redundant point, and the tilts beyond their noise at ``significance``: otherwise three points would tilt
the DEM by their own noise). The horizontal shift ``t_x``,
``t_y`` and the turn ``omega_z`` move the surface sideways, which changes heights only through the
gradient: on a plane a shift along the gradient is a vertical offset, a shift across it nothing, and a
turn about the vertical a cross-slope tilt, so there they cannot be told apart and are held (their
elevation effect is taken up by ``t_z`` and the tilts, which is all the as-built needs). A horizontal
parameter is fitted only where the terrain's relief determines it to ``max_horizontal_sigma_m`` and
the points keep two redundant (so that an outlier can still be named).

With two or more redundant points each point's residual, predicted from the others (leave-one-out,
``e_i / (1 - h_ii)`` with the hat matrix of the weighted design), is compared with its stated sigma
(and the DEM's); the worst beyond ``outlier_threshold`` is left out and the fit repeated. With one
redundant point every normalised leave-one-out residual has the same size, so a disagreement is
detected but the point cannot be named: that is an error.

The correction is applied only where it helps: where it is within the points' noise (chi-square of
the fitted parameters below its 95 % quantile), or where the leave-one-out RMS (three points: the
predicted one) is not below the RMS without correction, the placement is kept and the result says so.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import ControlPointError
from .geometry import make_T
from .io.control_points import MIN_POINTS, ControlPoints
from .io.dem import Dem, PointSample

log = logging.getLogger(__name__)

PARAMETERS = ("t_z", "omega_x", "omega_y", "t_x", "t_y", "omega_z")
"""The correction's parameters in the design's column order: the first three are fitted unless the points do
not show the tilts (then ``t_z`` alone)."""
BASE = 3
"""How many of ``PARAMETERS`` are the base model (vertical offset and the two tilts)."""


@dataclass(frozen=True)
class ControlConfig:
    """How control points adjust a placement."""

    outlier_threshold: float = 3.5
    """A point whose leave-one-out residual exceeds this many of its sigmas is left out (3.5 rather
    than 3: with 20 good points a 3-sigma gate would drop one in about 20 fits)."""
    max_horizontal_sigma_m: float = 0.005
    """A horizontal parameter is fitted only when the points determine it this well (the turn
    ``omega_z`` times the points' RMS radius); else it is held at zero. Tight, because a sideways
    motion shows only through the gradient, where the survey's own shape errors of a few mm weigh as
    much as the points' noise: on the tiny smooth-slope with 2 cm, a turn of 0.9 deg +- 0.3 was fitted
    that the survey did not have."""
    significance: float = 0.95
    """The correction is applied only when it differs from none at this confidence (chi-square of the
    fitted parameters with their covariance): a correction within the points' noise only adds it."""
    max_extrapolation_sigma_m: float = 0.05
    """The fitted correction's 1-sigma may not exceed this anywhere on the DEM (points along a line
    leave the tilt across it undetermined)."""
    gradient_window_m: float = 0.25
    """The DEM's gradient is taken over a box of this width (a 5 cm cell's own noise is too rough)."""
    datum_gate_m: float = 0.5
    """Points whose median offset from the survey exceeds this (or ``DATUM_GATE_SIGMAS`` of the placement's
    stated common sigma, at most ``DATUM_GATE_MAX_M``) are refused as a datum or unit mismatch, not fitted: an
    RTK-placed machine is not decimetres off, ellipsoidal against orthometric heights are tens of metres. A
    placement known to be off by more (a wrong antenna height) raises it; ``inf`` turns the gate off."""
    breakline_m: float = 0.005
    """A point in a hole of the DEM takes the plane through the cells about it only when they scatter about
    it by at most this (or three times their own noise): the survey's gridder's breakline
    (``SurveyConfig.breakline_m``). Beside a step the hole stays a hole and the point is off the area."""


@dataclass(frozen=True)
class ControlFit:
    """The placement correction fitted to control points, and how each point agreed."""

    centroid: np.ndarray
    """(3,) the centre of the DEM's cells about which ``omega`` turns, DEM units."""
    fitted: tuple[str, ...]
    """Names (``PARAMETERS``) of the parameters fitted."""
    held: tuple[str, ...]
    """Names of those held at zero (the terrain does not determine them)."""
    x: np.ndarray
    """(6,) every parameter in ``PARAMETERS`` order (held ones 0): t in DEM units, omega in radians."""
    cov: np.ndarray
    """(6, 6) their covariance (zero rows and columns for the held ones)."""
    names: tuple[str, ...]
    """(N,) the points' names."""
    xyz: np.ndarray
    """(N, 3) the points as read (recorded so that a report can tell its checkpoints from them)."""
    status: tuple[str, ...]
    """(N,) ``used``, ``outlier`` or ``off_area`` (no DEM height under the point: `surface_z`)."""
    residual_before: np.ndarray
    """(N,) z_ctrl - z_dem before the correction, DEM units (NaN off the area)."""
    residual_fit: np.ndarray
    """(N,) the same after the modelled correction (NaN off the area)."""
    residual_loo: np.ndarray
    """(N,) leave-one-out residuals of the used points (NaN for the others, and with no redundancy)."""
    normalised_loo: np.ndarray
    """(N,) ``residual_loo`` over its sigma (the outlier test; for outliers the value that dropped them)."""
    rms_before: float
    """RMS of ``residual_before`` over the used points."""
    rms_predicted: float
    """RMS of ``residual_loo`` over the used points; with no redundancy the predicted one (control sigma
    and correction sigma combined)."""
    correction_sigma: dict
    """``rms`` and ``max`` over the DEM's cells of the fitted correction's 1-sigma, DEM units."""
    applied: bool
    """False when the correction would not improve the placement (``reason`` says why)."""
    reason: str | None = None
    """Why the correction was not applied."""
    residual_after: np.ndarray | None = field(default=None)
    """(N,) z_ctrl - z on the corrected DEM (set by the caller once the outputs are re-made)."""
    prior: dict | None = None
    """The placement's stated sigma the points were weighed against (``sigma`` common, ``sigma_varying``, DEM
    units), each fitted parameter's ``gain`` (1: the points alone) and ``conflict`` (None, or the chi-square
    and bound by which the points contradicted the statement: then it was dropped, ``gain`` is empty and the
    tests decided); None: no statement, the tests decided."""

    @property
    def T_correction(self) -> np.ndarray:
        """4x4 rigid motion in the DEM's frame: ``p' = R (p - c) + c + t`` (the identity when not applied)."""
        if not self.applied:
            return np.eye(4)
        from scipy.spatial.transform import Rotation

        t = self.x[[3, 4, 0]]
        R = Rotation.from_rotvec(self.x[[1, 2, 5]]).as_matrix()
        c = self.centroid
        return make_T(R, c + t - R @ c)

    @property
    def outliers(self) -> tuple[str, ...]:
        return tuple(n for n, s in zip(self.names, self.status, strict=True) if s == "outlier")

    @property
    def off_area(self) -> tuple[str, ...]:
        return tuple(n for n, s in zip(self.names, self.status, strict=True) if s == "off_area")

    def summary(self, metres_per_unit: float = 1.0) -> dict:
        """survey.json's ``control`` block (without the file): parameters with sigmas, points in cm."""
        cm = 100.0 * metres_per_unit
        sd = np.sqrt(np.clip(np.diag(self.cov), 0, None))

        def par(i: int) -> dict:
            if PARAMETERS[i].startswith("t_"):
                return {"value_cm": float(self.x[i] * cm), "sigma_cm": float(sd[i] * cm)}
            return {"value_deg": math.degrees(self.x[i]), "sigma_deg": math.degrees(sd[i])}

        def c(v) -> float | None:
            return float(v * cm) if np.isfinite(v) else None

        after = self.residual_after if self.residual_after is not None else np.full(len(self.names), np.nan)
        return {
            "applied": self.applied,
            "reason": self.reason,
            "fitted": list(self.fitted),
            "held": list(self.held),
            "parameters": {
                PARAMETERS[i]: par(i) for i in range(len(PARAMETERS)) if PARAMETERS[i] in self.fitted
            },
            "centroid": [float(v) for v in self.centroid],
            "T_correction": self.T_correction.tolist(),
            "points_used": int(sum(s == "used" for s in self.status)),
            "outliers": list(self.outliers),
            "off_area": list(self.off_area),
            "rms_before_cm": c(self.rms_before),
            "rms_predicted_cm": c(self.rms_predicted),
            "rms_after_cm": c(_rms(after[np.array(self.status) == "used"])),
            "correction_sigma_cm": {k: c(v) for k, v in self.correction_sigma.items()},
            "prior": None
            if self.prior is None
            else {
                "common_cm": c(self.prior["sigma"]),
                "varying_cm": c(self.prior["sigma_varying"]),
                "gain": dict(self.prior["gain"]),
                "conflict": self.prior.get("conflict"),
            },
            "points": [
                {
                    "name": n,
                    "x": float(q[0]),
                    "y": float(q[1]),
                    "z": float(q[2]),
                    "status": s,
                    "before_cm": c(b),
                    "after_cm": c(a),
                    "loo_cm": c(o),
                    "loo_normalised": float(z) if np.isfinite(z) else None,
                }
                for n, q, s, b, a, o, z in zip(
                    self.names,
                    self.xyz,
                    self.status,
                    self.residual_before,
                    after,
                    self.residual_loo,
                    self.normalised_loo,
                    strict=True,
                )
            ],
        }


def _rms(v: np.ndarray) -> float:
    v = np.asarray(v, np.float64)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v**2))) if v.size else float("nan")


def surface_gradient(dem: Dem, window_m: float) -> np.ndarray:
    """(ny, nx, 2) dz/dx and dz/dy: the least-squares plane through the cells with data in a ``window_m`` box
    about each cell (NaN where under 30 % of the box holds data).

    A plane rather than the differences of the box's mean: beside a hole the mean is lopsided and its
    differences are biased (40 % on a 25 deg slope beside a 3 x 3 cell hole), while a plane through the
    cells that are there is not. The plane's moments are box sums (``uniform_filter``) of the cells' heights
    times their column and row, taken about each cell."""
    from scipy.ndimage import uniform_filter

    g = dem.grid
    z = dem.elevation.astype(np.float64)
    ok = np.isfinite(z)
    k = max(3, int(round(window_m / g.cell_m)) | 1)
    w = ok.astype(np.float64)
    # Heights about their median and columns, rows about the grid's centre: the moments about each cell
    # (the box sums less the cell's own offset times them) then cancel less.
    zw = np.where(ok, z - (np.median(z[ok]) if ok.any() else 0.0), 0.0)
    V, U = np.mgrid[0 : g.ny, 0 : g.nx].astype(np.float64)  # row, column
    U -= g.nx / 2
    V -= g.ny / 2

    def box(a: np.ndarray) -> np.ndarray:
        return uniform_filter(a, k, mode="constant")

    m0, mu, mv = box(w), box(w * U), box(w * V)
    muu, muv, mvv = box(w * U * U), box(w * U * V), box(w * V * V)
    mz, muz, mvz = box(zw), box(zw * U), box(zw * V)
    su, sv = mu - U * m0, mv - V * m0
    suu = muu - 2 * U * mu + U * U * m0
    suv = muv - U * mv - V * mu + U * V * m0
    svv = mvv - 2 * V * mv + V * V * m0
    suz, svz = muz - U * mz, mvz - V * mz
    N = np.stack([np.stack([m0, su, sv], -1), np.stack([su, suu, suv], -1), np.stack([sv, suv, svv], -1)], -2)
    rhs = np.stack([mz, suz, svz], -1)
    has = m0 > 0.3
    has &= np.abs(np.linalg.det(N)) > 1e-9 * np.maximum(m0, 1e-12) ** 3
    N[~has] = np.eye(3)
    coef = np.linalg.solve(N, rhs[..., None])[..., 0]
    # Row 0 is the largest y: dz/dy is minus the slope along the rows.
    out = np.stack([coef[..., 1], -coef[..., 2]], axis=-1) / g.cell_m
    out[~has] = np.nan
    return out


def design(q: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """(N, 6) the elevation change of each point per unit of each parameter (``PARAMETERS`` order).

    ``q`` (N, 3) points about the centroid, ``grad`` (N, 2) the surface gradient there."""
    qx, qy, qz = q.T
    gx, gy = grad.T
    one = np.ones_like(qx)
    return np.stack([one, qy + gy * qz, -qx - gx * qz, -gx, -gy, gx * qy - gy * qx], axis=1)


def _solve(A: np.ndarray, r: np.ndarray, w: np.ndarray):
    """Weighted least squares: parameters, covariance, leave-one-out residuals and their normalised values."""
    sw = np.sqrt(w)
    Aw, rw = A * sw[:, None], r * sw
    N = Aw.T @ Aw
    cov = np.linalg.inv(N)
    x = cov @ (Aw.T @ rw)
    h = np.einsum("ij,jk,ik->i", Aw, cov, Aw)
    e = r - A @ x
    free = 1.0 - h
    with np.errstate(divide="ignore", invalid="ignore"):
        loo = np.where(free > 1e-9, e / free, np.nan)
        z = np.where(free > 1e-9, e * sw / np.sqrt(free), np.nan)
    return x, cov, loo, z


def _choose(A: np.ndarray, w: np.ndarray, radius: float, cfg: ControlConfig) -> list[int]:
    """The columns to fit: the base three, plus the largest set of horizontal ones the points determine."""
    n = len(A)
    N = (A * w[:, None]).T @ A
    scale = np.array([1.0, 1.0, radius])  # omega_z as the sideways motion at the points' radius
    best: tuple[float, list[int]] | None = None
    for size in (3, 2, 1):
        if n < BASE + size + 2:
            continue
        for extra in itertools.combinations(range(BASE, len(PARAMETERS)), size):
            cols = list(range(BASE)) + list(extra)
            sub = N[np.ix_(cols, cols)]
            if np.linalg.cond(sub) > 1e12:
                continue
            sd = np.sqrt(np.diag(np.linalg.inv(sub))[BASE:]) * scale[[e - BASE for e in extra]]
            if np.all(sd <= cfg.max_horizontal_sigma_m) and (best is None or sd.max() < best[0]):
                best = (float(sd.max()), cols)
        if best is not None:
            return best[1]
    return list(range(BASE))


def fit_control(
    dem: Dem,
    points: ControlPoints,
    config: ControlConfig = ControlConfig(),
    metres_per_unit: float = 1.0,
    prior_sigma: tuple[float, float] | None = None,
    metres_per_vertical_unit: float | None = None,
) -> ControlFit:
    """Fit the placement correction of ``dem`` to ``points`` (both in the same frame and units).

    Parameters
    ----------
    dem : the survey's DEM (bands elevation and, if present, sigma).
    points : the control points (``read_control``).
    metres_per_unit : metres per unit of the DEM's coordinates (the points' sigmas are in metres).
    metres_per_vertical_unit : the same of its heights, where the CRS's vertical unit differs (None: the same);
        only the datum gate reads it.
    prior_sigma : the placement's own stated 1-sigma elevation error over the DEM, as its part common to
        every cell and the part that varies over them (survey.json's ``placement_budget``: the links'
        ``bias_cm`` and ``varying_cm``, root-sum-squared), DEM units. Given, the points and the placement
        are weighed against each other (:func:`_with_prior`) and the correction is always applied; None:
        the placement's error is unknown, and the correction is applied only where the points show it
        (the significance and leave-one-out tests).

    Raises
    ------
    ControlPointError
        Fewer than three points on the surveyed area (the others named); points along a line (tilt
        undetermined); with one redundant point, points that disagree beyond their sigmas.
    """
    g = dem.grid
    p = points.xyz
    x, y = p[:, 0], p[:, 1]
    at = surface_sample(dem, x, y, config.breakline_m / metres_per_unit)
    z_dem = at.value
    # The config's lengths are metres; the DEM's coordinates may be feet.
    grad_grid = surface_gradient(dem, config.gradient_window_m / metres_per_unit)
    # In a bridged hole the box about the point is mostly hole: the bridging plane's slope is the better one.
    grad = np.nan_to_num(np.where(at.bridged[:, None], at.gradient, g.sample(grad_grid, x, y)))
    # at.sigma is NaN without a sigma band: the points' own sigma then stands alone.
    sigma = np.hypot(points.sigma_m / metres_per_unit, np.nan_to_num(at.sigma))
    on = np.isfinite(z_dem)
    names = points.names
    where = f"control points {points.path}"
    if at.bridged.any():
        log.info(
            "%s: %s in a hole of the DEM: each takes the plane through the cells about it",
            where,
            ", ".join(names[i] for i in np.flatnonzero(at.bridged)),
        )
    if (~on).any():
        off = [names[i] for i in np.flatnonzero(~on)]
        if on.sum() < MIN_POINTS:
            X, Y = g.centers()
            ok = np.isfinite(dem.elevation)
            extent = (
                f"x {X[ok].min():.2f}..{X[ok].max():.2f}, y {Y[ok].min():.2f}..{Y[ok].max():.2f}"
                if ok.any()
                else "no cell"
            )
            raise ControlPointError(
                f"{where}: {int(on.sum())} of {len(p)} points lie on the surveyed area ({extent}); at least "
                f"{MIN_POINTS} are needed. Off the area: {', '.join(off)} (are they in the survey's frame?)"
                + swapped_hint(dem, x, y, int(on.sum()))
            )
        log.warning("%s: %d point(s) off the surveyed area, left out: %s", where, len(off), ", ".join(off))
    X, Y = g.centers()
    cells = np.isfinite(dem.elevation)
    c = np.array([X[cells].mean(), Y[cells].mean(), float(np.nanmedian(dem.elevation))])
    r = p[:, 2] - z_dem
    _datum_gate(
        r[on], p[on, 2], z_dem[on], where, metres_per_vertical_unit or metres_per_unit, prior_sigma, config
    )
    A = design(p - c, grad)
    # The correction's sigma is checked over the DEM's cells (a few thousand of them are plenty).
    step = max(1, int(cells.sum()) // 4000)
    cz = dem.elevation[cells][::step].astype(np.float64)
    cq = np.c_[X[cells][::step], Y[cells][::step], cz] - c
    cA = design(cq, np.nan_to_num(grad_grid[cells][::step]))
    w = 1.0 / sigma**2
    status = np.where(on, "used", "off_area").astype(object)
    dropped: list[tuple[int, float, float]] = []
    while True:
        use = status == "used"
        n = int(use.sum())
        if n < MIN_POINTS:
            raise ControlPointError(
                f"{where}: after leaving out the outlier(s) {', '.join(names[i] for i, _, _ in dropped)} "
                f"only {n} points remain; at least {MIN_POINTS} are needed"
            )
        q_use = (p - c)[use]
        radius = float(np.sqrt(np.mean(np.sum(q_use[:, :2] ** 2, axis=1)))) or 1.0
        if n > BASE:  # three points fit the offset alone (below), which any spread determines
            _check_spread(q_use, A[use][:, :BASE], w[use], cA[:, :BASE], where, config, metres_per_unit)
        cols = _choose(
            A[use],
            w[use],
            radius,
            replace(config, max_horizontal_sigma_m=config.max_horizontal_sigma_m / metres_per_unit),
        )
        xs, cov_s, loo, zn = _solve(A[use][:, cols], r[use], w[use])
        redundant = n - len(cols)
        worst = int(np.nanargmax(np.abs(zn))) if redundant >= 1 else -1
        if worst >= 0 and abs(zn[worst]) > config.outlier_threshold:
            if redundant == 1:
                listed = ", ".join(
                    f"{names[i]} {r[i] * 100 * metres_per_unit:+.1f} cm" for i in np.flatnonzero(use)
                )
                raise ControlPointError(
                    f"{where}: the {n} points disagree by {abs(zn[worst]):.1f} sigma, but with {n} points "
                    f"(one more than the {len(cols)} parameters) it cannot be told which is off; check them or "
                    f"add a point (residuals before: {listed})"
                )
            i = int(np.flatnonzero(use)[worst])
            log.warning(
                "%s: point %s is %.1f cm off the others (%.1f sigma): flagged as an outlier and left out",
                where,
                names[i],
                loo[worst] * 100 * metres_per_unit,
                abs(zn[worst]),
            )
            status[i] = "outlier"
            dropped.append((i, loo[worst], zn[worst]))
            continue
        break
    # Three points for three parameters: nothing checks the tilts, and a tilt fitted to 1 cm of point noise
    # over a few metres tilts the whole DEM (on the standard smooth-slope it took the std from 0.28 to
    # 1.94 cm), while a vertical offset alone still has two points to spare.
    if redundant == 0 and len(cols) > 1:
        log.warning(
            "%s: %d points: no point would check a tilt; the vertical offset alone is fitted (%s held)",
            where,
            n,
            ", ".join(PARAMETERS[i] for i in cols[1:]),
        )
        cols = [0]
        xs, cov_s, loo, zn = _solve(A[use][:, cols], r[use], w[use])
        redundant = n - 1
    # A set that had an outlier has shown itself less consistent than its sigmas: one point left to check
    # the tilts is too few (on the standard uneven-slope, 5 points less one outlier fitted 0.3 deg tilts to
    # the others' 2-3 cm local misfits and took the as-is std from 0.8 to 2.3 cm).
    if dropped and redundant == 1 and len(cols) > 1:
        log.warning(
            "%s: with %s left out, %d points remain: one would check the tilts; the vertical offset alone "
            "is fitted (%s held)",
            where,
            ", ".join(names[i] for i, _, _ in dropped),
            n,
            ", ".join(PARAMETERS[i] for i in cols[1:]),
        )
        cols = [0]
        xs, cov_s, loo, zn = _solve(A[use][:, cols], r[use], w[use])
        redundant = n - 1
    rms_before = _rms(r[use])
    from scipy.stats import chi2 as chi2_dist

    def assess(cols, xs, cov_s, loo, redundant, widen=True):
        """The fit's full covariance, correction sigma, predicted RMS and whether it is applied (and why not);
        ``widen``: the points alone (no prior), whose covariance the residuals' scatter may widen."""
        xfull = np.zeros(len(PARAMETERS))
        cov = np.zeros((len(PARAMETERS), len(PARAMETERS)))
        xfull[cols] = xs
        # Residuals beyond the stated sigmas widen the covariance by the a-posteriori variance factor; never narrow it
        # (with a prior, _with_prior has widened the points' part already).
        if redundant > 0 and widen:
            chi2 = float(np.sum(w[use] * (r[use] - A[use][:, cols] @ xs) ** 2))
            cov_s = cov_s * max(1.0, chi2 / redundant)
        cov[np.ix_(cols, cols)] = cov_s
        corr_sd = np.sqrt(np.clip(np.einsum("ij,jk,ik->i", cA, cov, cA), 0, None))
        corr = {"rms": _rms(corr_sd), "max": float(corr_sd.max()) if corr_sd.size else float("nan")}
        rms_pred = _rms(loo) if redundant > 0 else math.hypot(_rms(sigma[use]), corr["rms"])
        # The correction must stand out of the noise: x' C^-1 x against the chi-square quantile of its size.
        signif = float(xs @ np.linalg.solve(cov_s, xs))
        bound = float(chi2_dist.ppf(config.significance, len(cols)))
        reason = None
        if not signif > bound:
            reason = (
                f"the correction is within the points' noise (chi-square {signif:.1f} for {len(cols)} "
                f"parameters, {config.significance:.0%} bound {bound:.1f}): placement kept"
            )
        elif not rms_pred < rms_before:
            reason = (
                f"the correction would not improve the placement: RMS {rms_before * 100 * metres_per_unit:.2f} "
                f"cm without it, {rms_pred * 100 * metres_per_unit:.2f} cm predicted with it; placement kept"
            )
        return xfull, cov, corr, rms_pred, reason

    prior = conflict = None
    if prior_sigma is not None and np.all(np.isfinite(prior_sigma)):
        prior = _with_prior(A[use][:, cols], r[use], w[use], cols, prior_sigma, cq[:, :2], redundant)
        if prior["conflict"] is not None:
            log.warning(
                "%s: the points contradict the placement's stated sigma (%.2f cm common, %.2f cm varying; "
                "chi-square %.1f, %.1f%% bound %.1f): the statement is dropped and the points decide alone",
                where,
                prior_sigma[0] * 100 * metres_per_unit,
                prior_sigma[1] * 100 * metres_per_unit,
                prior["conflict"]["chi2"],
                100 * PRIOR_CONFLICT,
                prior["conflict"]["bound"],
            )
            prior, conflict = None, prior["conflict"]
        else:
            xs, cov_s = prior["x"], prior["cov"]
    xfull, cov, corr, rms_pred, reason = assess(cols, xs, cov_s, loo, redundant, widen=prior is None)
    if prior is not None:
        # The points' noise against the placement's own: what the significance and leave-one-out tests
        # decide without a prior, the weights decide here (a correction within the points' noise is
        # shrunk towards none by as much as the placement is better known than the points).
        reason = None
    if reason is not None and len(cols) > 1:
        # Few points badly spread can leave the tilts so loose that their leave-one-out predictions fail
        # (4 points on the standard flat: one predicted 24 cm off) while a clear common offset stands out.
        x1, c1, loo1, zn1 = _solve(A[use][:, [0]], r[use], w[use])
        alt = assess([0], x1, c1, loo1, n - 1)
        if alt[4] is None:
            log.warning(
                "%s: with the tilts %s; the vertical offset alone is applied (%s held)",
                where,
                reason.replace(": placement kept", "").replace("; placement kept", ""),
                ", ".join(PARAMETERS[i] for i in cols[1:]),
            )
            cols, xs, loo, zn, redundant = [0], x1, loo1, zn1, n - 1
            xfull, cov, corr, rms_pred, reason = alt
    if reason is not None:
        log.warning("%s: %s", where, reason)
    applied = reason is None
    loo_all = np.full(len(p), np.nan)
    z_all = np.full(len(p), np.nan)
    loo_all[use] = loo
    z_all[use] = zn
    for i, lv, zv in dropped:
        loo_all[i], z_all[i] = lv, zv
    fit_res = np.where(on, r - A @ xfull, np.nan)
    fitted = tuple(PARAMETERS[i] for i in cols)
    held = tuple(k for k in PARAMETERS if k not in fitted)
    if prior is not None:
        log.info(
            "%s: weighed against the placement's stated %.2f cm common, %.2f cm varying: %s",
            where,
            prior_sigma[0] * 100 * metres_per_unit,
            prior_sigma[1] * 100 * metres_per_unit,
            ", ".join(
                f"{PARAMETERS[i]} {k:.0%} of the points' own"
                for i, k in zip(cols, prior["gain"], strict=True)
            ),
        )
    return ControlFit(
        c,
        fitted,
        held,
        xfull,
        cov,
        names,
        p,
        tuple(status.tolist()),
        np.where(on, r, np.nan),
        fit_res,
        loo_all,
        z_all,
        rms_before,
        rms_pred,
        corr,
        applied,
        reason,
        prior=None
        if prior is None and conflict is None
        else {
            "sigma": float(prior_sigma[0]),
            "sigma_varying": float(prior_sigma[1]),
            "gain": {}
            if prior is None
            else {PARAMETERS[i]: float(k) for i, k in zip(cols, prior["gain"], strict=True)},
            "conflict": conflict,
        },
    )


PRIOR_CONFLICT = 0.999
"""The points contradict the placement's stated sigma when the difference between their correction and none
is beyond this quantile of its chi-square (both covariances added): the statement is then dropped."""


def _with_prior(
    A: np.ndarray,
    r: np.ndarray,
    w: np.ndarray,
    cols: list[int],
    prior_sigma: tuple[float, float],
    q_cells: np.ndarray,
    redundant: int,
) -> dict:
    """The correction weighed against the placement's stated sigma: ``x = (A'WA + P^-1)^-1 A'W r``.

    The prior ``P`` is the placement's error as the budget states it, taken as independent per parameter:
    its common part ``prior_sigma[0]`` on the vertical offset, and its varying part ``prior_sigma[1]``
    shared by the two tilts, half its variance each, a tilt about x moving the DEM's cells (``q_cells``,
    about the centroid) by its angle times their RMS y, a tilt about y by their RMS x; a horizontal
    parameter fitted from the relief keeps no prior (its sigma is already held to a few mm). With five 1 cm
    points and a placement stated at 3 cm the offset is 98 % the points' own; with a placement stated
    better than the points, mostly the placement's. The residuals beyond the points' sigmas widen the
    points' part by the a-posteriori factor (as the fit without prior does), so an inflated spread does not
    pass for precision.

    A statement the points contradict (the points-only correction against none, with the points' and the
    prior's covariances added, beyond ``PRIOR_CONFLICT`` of its chi-square: a placement stated better than
    it is, a tilt assumed level, a link the budget could not state) is not used: ``conflict`` holds the
    chi-square and its bound, and the caller fits the points alone.

    Returns ``x``, ``cov`` (the posterior), ``gain`` (each parameter's posterior over its points-only
    estimate; 1: the points alone, 0: the placement kept) and ``conflict`` (None, or the test's figures).
    """
    from scipy.stats import chi2 as chi2_dist

    Wn = (A * w[:, None]).T
    N = Wn @ A
    x_ls = np.linalg.solve(N, Wn @ r)
    if redundant > 0:
        chi2 = float(np.sum(w * (r - A @ x_ls) ** 2))
        N = N / max(1.0, chi2 / redundant)
    qx = max(float(np.sqrt(np.mean(q_cells[:, 0] ** 2))), 1e-9)
    qy = max(float(np.sqrt(np.mean(q_cells[:, 1] ** 2))), 1e-9)
    # A part of 0 (a true rig's gauge) would pin the parameter exactly: floor both at a micrometre.
    common, varying = max(prior_sigma[0], 1e-6), max(prior_sigma[1], 1e-6)
    p_var = np.full(len(cols), np.inf)
    for j, c in enumerate(cols):
        if PARAMETERS[c] == "t_z":
            p_var[j] = common**2
        elif PARAMETERS[c] == "omega_x":  # moves a cell by omega * y
            p_var[j] = varying**2 / 2.0 / qy**2
        elif PARAMETERS[c] == "omega_y":  # by omega * x
            p_var[j] = varying**2 / 2.0 / qx**2
    pinv = np.where(np.isfinite(p_var), 1.0 / p_var, 0.0)
    # The points against the statement: x_ls ~ N(0, N^-1 + P) if the statement is right.
    stated = np.isfinite(p_var)
    C = np.linalg.inv(N)[np.ix_(stated, stated)] + np.diag(p_var[stated])
    xs = x_ls[stated]
    stat = float(xs @ np.linalg.solve(C, xs))
    bound = float(chi2_dist.ppf(PRIOR_CONFLICT, int(stated.sum())))
    conflict = None if stat <= bound else {"chi2": stat, "bound": bound}
    cov = np.linalg.inv(N + np.diag(pinv))
    x = cov @ (N @ x_ls)
    gain = np.diag(cov @ N)
    return {"x": x, "cov": cov, "gain": gain, "conflict": conflict}


def _check_spread(
    q: np.ndarray,
    A: np.ndarray,
    w: np.ndarray,
    cells_A: np.ndarray,
    where: str,
    config: ControlConfig,
    metres_per_unit: float,
) -> None:
    """Offset and tilt must be determined over the whole DEM: points along a line leave the tilt across it free."""
    N = (A * w[:, None]).T @ A
    sv = np.linalg.svd(q[:, :2] - q[:, :2].mean(0), compute_uv=False)
    across = float(sv[-1] / math.sqrt(len(q)))
    along = float(sv[0] / math.sqrt(len(q)))
    if np.linalg.cond(N) < 1e12:
        cov = np.linalg.inv(N)
        sd = float(np.sqrt(np.clip(np.einsum("ij,jk,ik->i", cells_A, cov, cells_A), 0, None)).max())
        if sd <= config.max_extrapolation_sigma_m / metres_per_unit:
            return
        detail = f"the fitted tilt's 1-sigma would reach {sd * 100 * metres_per_unit:.0f} cm on the DEM"
    else:
        detail = "the tilt across their line is undetermined"
    raise ControlPointError(
        f"{where}: the {len(q)} points on the surveyed area lie nearly along a line (RMS spread "
        f"{along * metres_per_unit:.2f} m along it, {across * metres_per_unit:.3f} m across): {detail}; "
        "add a point away from the line"
    )


DATUM_GATE_SIGMAS = 20.0
"""The datum gate (``ControlConfig.datum_gate_m``) widens to this many of the placement's stated common sigma,
up to ``DATUM_GATE_MAX_M``: a placement stated loosely may be off by more than half a metre."""
DATUM_GATE_MAX_M = 5.0
"""However loosely the placement is stated, an offset beyond this is a datum's (a geoid's separation is tens of
metres almost everywhere) rather than a placement error's; ``ControlConfig.datum_gate_m`` above it still wins."""
FEET_PER_METRE = 1.0 / 0.3048


def _datum_gate(
    r: np.ndarray,
    z_points: np.ndarray,
    z_dem: np.ndarray,
    where: str,
    metres_per_vertical_unit: float,
    prior_sigma: tuple[float, float] | None,
    config: ControlConfig,
) -> None:
    """A ControlPointError when the points sit a datum's or a unit's distance from the survey (their median
    residual ``r``, vertical DEM units): fitted, that offset would move the survey by it, silently."""
    if r.size == 0:
        return
    k = metres_per_vertical_unit
    off_m = float(np.median(r)) * k
    gate = config.datum_gate_m
    if prior_sigma is not None and np.isfinite(prior_sigma[0]):
        gate = max(gate, min(DATUM_GATE_SIGMAS * float(prior_sigma[0]) * k, DATUM_GATE_MAX_M))
    if abs(off_m) <= gate:
        return
    # The ratio tells feet from metres only where heights are well away from 0 (a site at 30 m, not the
    # vehicle frame's ground at about -2 m, where any offset makes some ratio).
    z0 = float(np.median(z_dem)) * k
    ratio = float(np.median(z_points) / np.median(z_dem)) if abs(z0) > 5.0 else float("nan")
    units = [
        what
        for kf, what in ((FEET_PER_METRE, "feet against metres"), (1 / FEET_PER_METRE, "metres against feet"))
        if math.isfinite(ratio) and abs(ratio / kf - 1) < 0.01
    ]
    why = (
        f" Their heights are {ratio:.3f} times the survey's: {units[0]}?"
        if units
        else " A vertical datum mismatch (ellipsoidal against orthometric heights, a missing geoid model), or a "
        "placement off by that much (a wrong antenna height)?"
    )
    spread = float(np.std(r)) * k
    raise ControlPointError(
        f"{where}: the points lie {abs(off_m):.2f} m {'above' if off_m > 0 else 'below'} the survey (median of "
        f"{r.size}, spread {spread:.2f} m), more than the {gate:.2f} m a placement error is taken to be "
        f"(ControlConfig.datum_gate_m).{why} Give the points in the survey's frame and vertical datum, or, for a "
        "placement known to be that far off, raise the gate"
    )


def swapped_hint(dem: Dem, x: np.ndarray, y: np.ndarray, on: int) -> str:
    """A sentence for a message about points off the DEM when more of them lie on it with x and y swapped
    (a file whose x is the northing, as Swedish, German or South African practice writes it); else ''."""
    swapped = int(np.isfinite(dem.grid.sample_at_points(dem.elevation, y, x).value).sum())
    if swapped <= on:
        return ""
    return (
        f". With x and y swapped {swapped} of {len(x)} would lie on it: is x the northing in this file? Name "
        "the columns easting, northing (or E, N) in its header, or give its column order (e.g. PNEZD)"
    )


def surface_sample(dem: Dem, x: np.ndarray, y: np.ndarray, breakline: float = np.inf) -> PointSample:
    """The DEM's height (and sigma) at points, small holes bridged (:meth:`io.dem.Grid.sample_at_points`):
    a point beside a hole keeps its cell's height, and one in a hole with data all round on a plane (within
    ``breakline``, DEM units, or three times the cells' sigma) the plane's, rather than being taken off the
    area."""
    sigma = dem.bands.get("sigma")
    return dem.grid.sample_at_points(dem.elevation, x, y, sigma, breakline)


def surface_z(dem: Dem, x: np.ndarray, y: np.ndarray, breakline: float = np.inf) -> np.ndarray:
    """(N,) :func:`surface_sample`'s height (NaN: off the area)."""
    return surface_sample(dem, x, y, breakline).value


def residuals(
    dem: Dem, points: ControlPoints, config: ControlConfig = ControlConfig(), metres_per_unit: float = 1.0
) -> np.ndarray:
    """(N,) z_ctrl - z_dem at each point, DEM units (NaN off the surveyed area), sampled as :func:`fit_control`
    samples them."""
    p = points.xyz
    return p[:, 2] - surface_z(dem, p[:, 0], p[:, 1], config.breakline_m / metres_per_unit)
