"""What every step of a survey starts from (its ``poses`` stage): the sweep, the rig, the prior as a
surface, the region surveyed, and every frame's pose from its joint readings with their covariance."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.dem import Dem
from ..rig import Rig
from ..site import Site
from . import ba
from .config import SurveyConfig
from .klt import PriorSurface
from .poses import kinematic_poses
from .sweep import Sweep, load_sweep


@dataclass(frozen=True)
class SurveyInputs:
    """The sweep and what is known of it before any image is looked at."""

    sweep: Sweep
    """Joint readings and image paths (``load_sweep``)."""
    rig: Rig
    """The calibrated rig: cameras, stereo extrinsic, kinematic chain."""
    surface: PriorSurface
    """The LiDAR prior, holes filled and edges extended, for ray casts and predictions."""
    roi: tuple[float, float, float, float]
    """``(xmin, xmax, ymin, ymax)`` surveyed, vehicle frame, metres (``survey_roi``)."""
    T_vehicle_left: np.ndarray
    """(F, 4, 4) each frame's left-camera pose from its joint readings (``kinematic_poses``)."""
    pose_cov: np.ndarray
    """(F, 6, 6) those poses' covariance from the sensors' accuracies (``ba.pose_prior_covariance``)."""
    config: SurveyConfig
    """The survey's options."""


def survey_inputs(site: Site, rig: Rig, prior: Dem, config: SurveyConfig) -> SurveyInputs:
    """Read and check the sweep (``load_sweep``), and place every frame by its joint readings.

    Raises
    ------
    InputDataError, DegenerateCaptureError
        From ``load_sweep``: images missing or not the rig's size, too few frames.
    """
    sweep = load_sweep(site, rig)
    surface = PriorSurface(prior)
    roi = survey_roi(config, site, prior)
    T_kin = kinematic_poses(rig, sweep.readings_deg)
    cov = ba.pose_prior_covariance(rig, sweep.readings_deg)
    return SurveyInputs(sweep, rig, surface, roi, T_kin, cov, config)


def survey_roi(config: SurveyConfig, site: Site, prior: Dem) -> tuple[float, float, float, float]:
    """The region surveyed: ``config.roi``, else the site's ``roi_vehicle_m``, else the prior's extent."""
    if config.roi is not None:
        return tuple(float(v) for v in config.roi)
    if site.roi_vehicle_m is not None:
        return site.roi_vehicle_m
    g = prior.grid
    return (g.x0_m, g.x0_m + g.nx * g.cell_m, g.y0_m, g.y0_m + g.ny * g.cell_m)
