"""The survey's outputs adjusted to control points: the placement corrected, then every output made again.

The correction (inspect_cli/control.py) is fitted to the DEM made with the placement as it was, and
applied to the placement itself, not to the grids: in site coordinates ``T_site_vehicle`` becomes
``T_correction @ T_site_vehicle``; in the vehicle frame (a site without a CRS, control points in the
vehicle frame) the dense points and the poses are moved by ``T_correction``. The cloud, the DEM and
the poses are then made again from the survey's vehicle-frame results, so that every output agrees,
and the points' residuals after are measured on the new DEM.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..control import ControlConfig, fit_control, residuals
from ..site_frame import apply
from .site_coords import OutputCloud, output_cloud


def placed_cloud(
    inputs, points_m: np.ndarray, sigma_z_m: np.ndarray, T_vehicle_left: np.ndarray
) -> OutputCloud:
    """``output_cloud``, corrected by ``inputs.control`` when the survey has control points.

    The frame record gets a ``control`` block (survey.json): the file and its sha256, the frame the
    points are in, and the fit's summary (``ControlFit.summary``)."""
    cloud = output_cloud(inputs, points_m, sigma_z_m, T_vehicle_left)
    ctrl = inputs.control
    if ctrl is None:
        return cloud
    f = inputs.site_frame
    mpu = 1.0 if f is None else f.crs.metres_per_unit
    fit = fit_control(cloud.dem, ctrl, ControlConfig(), mpu)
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
    fit = replace(fit, residual_after=residuals(cloud.dem, ctrl))
    block = {
        "file": str(ctrl.path),
        "sha256": ctrl.sha256,
        "frame": "vehicle frame (m)" if f is None else f"site coordinates ({f.crs.text}, {f.crs.units_note})",
        **fit.summary(mpu),
    }
    return replace(cloud, frame={**cloud.frame, "control": block})
