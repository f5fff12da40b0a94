"""What every step of a survey starts from (its ``poses`` stage): the sweep, the rig, the prior as a
surface, the region surveyed, and every frame's pose from its joint readings with their covariance."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..io.control_points import ControlPoints
from ..io.dem import Dem
from ..io.gnss import GnssFixes
from ..placement import placement_fixes, placement_of
from ..rig import Rig, transform_name
from ..site import Site
from . import ba
from .config import SurveyConfig
from .klt.prior_guess import PriorSurface
from .poses import kinematic_poses
from .site_coords import SiteFrame, check_prior_covers, dem_cells_xy, prior_in_vehicle_frame
from .sweep import Sweep, load_sweep

log = logging.getLogger(__name__)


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
    site_frame: SiteFrame | None = None
    """The site CRS and the vehicle's placement in it (outputs in site coordinates); None: vehicle frame."""
    prior_frame: str = "vehicle"
    """The frame the prior file was in: ``vehicle`` or its CRS (then resampled into the vehicle frame)."""
    cells_xy: np.ndarray | None = None
    """(M, 2) vehicle-frame centres of the output DEM's cells, one dense patch each (``dem_cells_xy``)."""
    record: dict | None = None
    """survey.json's ``inputs``: site, survey time, rig and prior files with their sha256."""
    gnss_fixes: GnssFixes | None = None
    """gnss.csv's fixes when they placed the vehicle (the error budget linearises their fit); else None."""
    control: ControlPoints | None = None
    """Control points the placement is adjusted to (``control_points.placed_cloud``); None: none."""
    summary_extra: dict | None = None
    """Keys survey.json holds beside the survey's own (the coarse-to-fine ``prior`` and ``inputs.prior``
    record), written with the rest: the output folder is whole when it appears."""


def survey_inputs(
    site: Site,
    rig: Rig,
    prior: Dem,
    config: SurveyConfig,
    prior_name: str = "prior",
    sweep: Sweep | None = None,
) -> SurveyInputs:
    """Read and check the sweep (``load_sweep``), place every frame by its joint readings, and read the
    prior in the vehicle frame (by its own CRS tag) and the vehicle in the site CRS (``placement_of``).

    Raises
    ------
    InputDataError, DegenerateCaptureError
        From ``load_sweep``: images missing or not the rig's size, too few frames; a prior in another
        frame than the site's, or one that does not meet the region surveyed.

    ``sweep``: the sweep already read (a second survey of it with another rig, ``refine_mount``); the rig may
    then be one whose pair is already called left and right.
    """
    sweep = sweep if sweep is not None else load_sweep(site, rig)
    note = rig_placement_note(rig)
    if note:
        log.warning(note)
    # From here on the pair is left (reference) and right, whatever the rig calls them.
    rig = rig.stereo_as_left_right()
    placement = placement_of(site, rig, sweep.timestamps_s, sweep.readings_deg[:, 0])
    frame = SiteFrame(site.site_crs, placement) if placement is not None else None
    roi_given = config.roi is not None or site.roi_vehicle_m is not None
    prior_v = prior_in_vehicle_frame(
        prior, prior_name, site, frame, survey_roi(config, site, prior) if roi_given else None
    )
    roi = survey_roi(config, site, prior_v)
    check_prior_covers(prior_v, prior_name, roi, f"prior frame: {prior.crs or 'vehicle'}")
    surface = PriorSurface(prior_v)
    T_kin = kinematic_poses(rig, sweep.readings_deg)
    cov = ba.pose_prior_covariance(rig, sweep.readings_deg, rig.joint_sigmas_deg)
    cells = dem_cells_xy(frame, roi, config.cell_m, surface)
    # The fixes as the placement fitted them (orthometric heights, the rig antenna's sigmas).
    fixes = (
        placement_fixes(site, rig, frame.crs)[0]
        if placement is not None and placement.source == "gnss"
        else None
    )
    return SurveyInputs(
        sweep, rig, surface, roi, T_kin, cov, config, frame, prior.crs or "vehicle", cells, gnss_fixes=fixes
    )


CAD_MOUNTS = ("nominal", "survey")
"""Sources of a camera mount at CAD quality: ``nominal``, and ``survey`` (``mount_check.motion.REFINED_SOURCE``,
not imported: that package imports this module), whose x, y and roll only the sweep refined."""


def rig_placement_note(rig: Rig) -> str | None:
    """What limits the placement for lack of sensors (None when the rig has the LiDARs to calibrate it by)."""
    if rig.lidars:
        ref = rig.stereo_pair[0] if rig.stereo_pair else None
        link = rig.links.get(ref) if ref else None
        mount = rig.transforms.get(transform_name(link, ref)) if link else None
        # A mount the sweep refined (``mount_check.refined_rig``) is still the CAD one but for its x, y and roll.
        if (
            (rig.lidar_on("boom") and rig.lidar_on("cabin"))
            or mount is None
            or mount.source not in CAD_MOUNTS
        ):
            return None
        # One LiDAR (or none on the boom and the cabin): l2c ties the cameras to it, s2v cannot run.
        return (
            f"rig '{rig.name}' has no LiDAR on the boom and one on the cabin: the camera's mount ({mount.name}) "
            "and the boom axis cannot be calibrated (s2v needs both), so the placement is at the rig's CAD quality"
        )
    return (
        f"rig '{rig.name}' has no LiDAR: the camera's mount on the boom (T_boom_left) and the boom axis cannot be "
        "calibrated (l2c and s2v need one), so the as-built's placement is at the rig's CAD quality"
    )


def survey_roi(config: SurveyConfig, site: Site, prior: Dem) -> tuple[float, float, float, float]:
    """The region surveyed: ``config.roi``, else the site's ``roi_vehicle_m``, else the (vehicle-frame) prior's extent."""
    if config.roi is not None:
        return tuple(float(v) for v in config.roi)
    if site.roi_vehicle_m is not None:
        return site.roi_vehicle_m
    g = prior.grid
    return (g.x0_m, g.x0_m + g.nx * g.cell_m, g.y0_m, g.y0_m + g.ny * g.cell_m)
