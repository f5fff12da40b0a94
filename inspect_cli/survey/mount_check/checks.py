"""The survey's mount checks: every reference the survey has, run and gathered into one ``MountCheck``."""

from __future__ import annotations

import math

import numpy as np

from ...rig import Rig
from ..adjustment import SparseStart
from ..inputs import SurveyInputs
from .fits import epipolar_offset, placement_noise, poses_offset, prior_offset
from .motion import cabin_geometry, rig_mount_covariance
from .records import COMPONENTS, MountCheck, MountCheckConfig, MountEstimate
from .references import sparse_stereo_pairs, stereo_pairs, visual_poses


def check_sweep(
    inputs: SurveyInputs,
    start: SparseStart,
    T_survey: np.ndarray,
    points: np.ndarray,
    sigma_z: np.ndarray,
    config: MountCheckConfig = MountCheckConfig(),
) -> MountCheck:
    """The multi-view survey's mount check: its poses, its points against the prior, its stereo tracks.

    Parameters
    ----------
    inputs : the survey's inputs (rig, readings, their pose covariance, the prior).
    start : the bundle adjustment's start (its tracks and used frames): ``visual_poses`` are compared
        with the kinematic ones.
    T_survey : (F, 4, 4) the survey's adjusted poses.
    points, sigma_z : (N, 3) the dense points (vehicle frame) and (N,) their vertical 1-sigma.
    """
    rig, sweep = inputs.rig, inputs.sweep
    used = start.used
    est: list[MountEstimate] = []
    scatter: dict = {}
    cov = None
    if len(used) >= 3:
        e, scatter["poses"], cov = poses_offset(
            rig, sweep.readings_deg[used], visual_poses(start, T_survey), inputs.pose_cov[used], config
        )
        est += e
    est += _prior_and_stereo(
        inputs, points, sigma_z, len(sweep), stereo_pairs(start.problem.obs), config, scatter
    )
    return _check(inputs, est, scatter, cov)


def check_pair(
    inputs: SurveyInputs,
    frame: int,
    images: tuple[np.ndarray, np.ndarray],
    points: np.ndarray,
    sigma_z: np.ndarray,
    config: MountCheckConfig = MountCheckConfig(),
) -> MountCheck:
    """The single-view survey's mount check: its points against the prior and the pair's epipolar
    residual (one frame has no relative motion to compare with the chain's)."""
    scatter: dict = {}
    est = _prior_and_stereo(inputs, points, sigma_z, 1, sparse_stereo_pairs(*images), config, scatter)
    return _check(inputs, est, scatter)


def _prior_and_stereo(
    inputs: SurveyInputs,
    points,
    sigma_z,
    n_frames: int,
    pairs: tuple,
    config: MountCheckConfig,
    scatter: dict,
) -> list[MountEstimate]:
    """The two references both surveys share: the points against a measured prior (never a guess prior:
    ``_prior_is_measured``), over ``n_frames`` frames' placement noise, and the stereo ``pairs``' epipolar
    residual; their scatter goes into ``scatter``."""
    rig = inputs.rig
    est: list[MountEstimate] = []
    if _prior_is_measured(inputs):
        e, scatter["prior"], _ = prior_offset(
            points, sigma_z, inputs.surface.dem, placement_noise(n_frames), config, *_mount_prior(inputs)
        )
        est += e
    e, scatter["stereo"] = epipolar_offset(
        rig.camera("left"), rig.camera("right"), rig.T("T_right_left"), *pairs, config, _stereo_sigma_deg(rig)
    )
    return est + e


def _prior_is_measured(inputs: SurveyInputs) -> bool:
    """Whether the prior is a measurement of this ground to hold the survey against (not a guess such as the
    design, nor the refined prior a first pass over a guess made: ``survey.guess_prior``)."""
    return inputs.config.prior_kind != "guess"


def _mount_prior(inputs: SurveyInputs) -> tuple[np.ndarray, float]:
    """The rig's calibration covariance of the offset and the camera's range, at the sweep's boom reading."""
    boom = float(np.median(inputs.sweep.readings_deg[:, 1]))
    _, c, _ = cabin_geometry(inputs.rig, boom)
    return rig_mount_covariance(inputs.rig, boom), float(np.hypot(c[0], c[1]))


def _stereo_sigma_deg(rig: Rig) -> tuple[float, float]:
    """The rig's calibration sigma of ``T_right_left``'s turn about x and z (0 when it states none)."""
    cov = rig.transforms["T_right_left"].covariance if "T_right_left" in rig.transforms else None
    if cov is None:
        return 0.0, 0.0
    return math.degrees(math.sqrt(cov[0][0])), math.degrees(math.sqrt(cov[2][2]))


def _check(
    inputs: SurveyInputs, est: list[MountEstimate], scatter: dict, poses_cov: np.ndarray | None = None
) -> MountCheck:
    refs = {e.reference for e in est}
    seen = {"roll_deg", "x_m", "y_m"} if "poses" in refs else set()
    if "prior" in refs:  # as the DEM's tilt and offset
        seen |= {"pitch_deg", "z_m"}
    unseen = tuple(c for c in COMPONENTS if c not in seen)
    rec = (inputs.record or {}).get("rig")
    rig = rec["path"] if rec else f"'{inputs.rig.name}'"
    cov = None if poses_cov is None else tuple(map(tuple, np.asarray(poses_cov, float).tolist()))
    return MountCheck(tuple(est), unseen, rig, {k: float(v) for k, v in scatter.items()}, cov)
