"""The survey's outputs adjusted to control points: the placement corrected, then every output made again.

The correction (inspect_cli/control.py) is fitted to the DEM made with the placement as it was, and
applied to the placement itself, not to the grids: in site coordinates ``T_site_vehicle`` becomes
``T_correction @ T_site_vehicle``; in the vehicle frame (a site without a CRS, control points in the
vehicle frame) the dense points and the poses are moved by ``T_correction``. The cloud, the DEM and
the poses are then made again from the survey's vehicle-frame results, so that every output agrees,
and the points' residuals after are measured on the new DEM.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..control import BASE, PARAMETERS, ControlConfig, fit_control, residuals
from ..site_frame import apply
from .placement_budget import survey_budget
from .site_coords import OutputCloud, output_cloud


def placed_cloud(
    inputs,
    points_m: np.ndarray,
    sigma_z_m: np.ndarray,
    T_vehicle_left: np.ndarray,
    budget_frames: np.ndarray | None = None,
) -> tuple[OutputCloud, dict]:
    """``output_cloud``, corrected by ``inputs.control`` when the survey has control points, and survey.json's
    ``placement_sigma_cm`` and ``placement_budget`` (``survey_budget``; ``budget_frames`` as it takes them).

    The points are weighed against the placement's stated sigma, the budget's (``budget_prior``,
    ``fit_control``'s prior), so a placement known better than the points moves less. The frame record gets a ``control``
    block (survey.json): the file and its sha256, the frame the points are in, and the fit's summary
    (``ControlFit.summary``). With the correction applied the stated sigma is the fit's (:func:`after_control`)."""
    cloud = output_cloud(inputs, points_m, sigma_z_m, T_vehicle_left)
    budget = survey_budget(inputs, cloud.dem, budget_frames)
    ctrl = inputs.control
    if ctrl is None:
        return cloud, budget
    f = inputs.site_frame
    mpu = 1.0 if f is None else f.crs.metres_per_unit
    config = ControlConfig(datum_gate_m=inputs.config.control_max_offset_m)
    mpv = None if f is None else f.crs.metres_per_vertical_unit
    fit = fit_control(
        cloud.dem, ctrl, config, mpu, prior_sigma=budget_prior(budget, mpu), metres_per_vertical_unit=mpv
    )
    if fit.applied:
        C = fit.T_correction
        if f is None:
            T = np.einsum("ij,fjk->fik", C, T_vehicle_left)
            cloud = output_cloud(inputs, apply(C, points_m), sigma_z_m, T)
        else:
            placement = replace(f.placement, T_site_vehicle=C @ f.placement.T_site_vehicle)
            cloud = output_cloud(
                replace(inputs, site_frame=replace(f, placement=placement)),
                points_m,
                sigma_z_m,
                T_vehicle_left,
            )
            cloud.frame["placement"]["corrected_by_control"] = True
    fit = replace(fit, residual_after=residuals(cloud.dem, ctrl, config, mpu))
    block = {
        "file": str(ctrl.path),
        "sha256": ctrl.sha256,
        "frame": "vehicle frame (m)" if f is None else f"site coordinates ({f.crs.text}, {f.crs.units_note})",
        **fit.summary(mpu),
    }
    return replace(cloud, frame={**cloud.frame, "control": block}), after_control(budget, block)


def budget_prior(budget: dict, metres_per_unit: float) -> tuple[float, float] | None:
    """The budget's stated error as (common, varying) 1-sigmas in DEM units: its links' ``bias_cm`` and
    ``varying_cm`` root-sum-squared (links without finite figures, e.g. a tilt not measured, left out as the
    total leaves them: points that show such an error contradict the statement, and ``fit_control`` then
    drops it); None without a budget."""
    b = budget.get("placement_budget") or {}
    links = [
        ln
        for ln in b.get("links", [])
        if all(
            isinstance(ln.get(k), (int, float)) and math.isfinite(ln[k]) for k in ("bias_cm", "varying_cm")
        )
    ]
    if not links:
        return None
    bias = math.sqrt(sum(ln["bias_cm"] ** 2 for ln in links))
    varying = math.sqrt(sum(ln["varying_cm"] ** 2 for ln in links))
    return bias / 100.0 / metres_per_unit, varying / 100.0 / metres_per_unit


HORIZONTAL = frozenset(PARAMETERS[BASE:])
"""The control fit's parameters that move the DEM horizontally (``t_x``, ``t_y``, ``omega_z``): held on a plane."""


def after_control(budget: dict, control: dict) -> dict:
    """survey.json's ``placement_sigma_cm`` and ``placement_budget`` once control points corrected the placement.

    The stated sigma is the correction's posterior sigma over the DEM (``correction_sigma_cm.rms``: the
    vertical offset and the tilts, the points weighed against the chain) with what of the chain no plane
    takes up (the budget's ``nonplanar_cm``: a horizontal shift or a turn over relief, which an offset and
    two tilts cannot correct) added in quadrature, unless the fit took the shift and the turn too; the chain's links stay in the budget as they were, with
    their total as ``total_cm_before_control``. On a plane a horizontal shift or a turn is an offset and a
    tilt, which the fit takes up. Unchanged when the correction was not applied."""
    if not control.get("applied"):
        return budget
    fitted = control["correction_sigma_cm"]["rms"]
    b = dict(budget["placement_budget"])
    rest = b.get("nonplanar_cm")
    rest = float(rest) if isinstance(rest, (int, float)) and math.isfinite(rest) else 0.0
    if not set(control.get("held") or ()) & HORIZONTAL:
        # Every link is a small rigid motion: with the shift and the turn fitted too, the fit takes it all up.
        rest = 0.0
    sigma = math.hypot(fitted, rest)
    b["control"] = {
        "points": control["points_used"],
        "sigma_cm": sigma,
        "fit_sigma_cm": fitted,
        "nonplanar_cm": rest,
        "total_cm_before_control": b.get("total_cm"),
        "note": "the placement corrected to control points: its offset and tilts carry the fit's sigma, and "
        "what of the chain no plane takes up stays",
    }
    return {"placement_sigma_cm": round(float(sigma), 4), "placement_budget": b}
