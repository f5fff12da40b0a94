"""Is the stereo camera where the rig says? The survey's own data against its two unused references.

A camera knocked on its boom mount (``T_boom_left``), a rig of another machine, or one camera moved
against the other (``T_right_left``) still gives a plausible DEM. Three checks, each seeing what it can:

- ``poses``: the bundle adjustment's relative poses (image-determined: its gauge is free, the readings'
  priors only place the sweep) against the kinematic ones. A mount offset is the same rigid motion in
  the cabin frame at every frame (a hand-eye problem). A swing about one axis cannot show a rotation
  about the swing axis or a vertical shift (they equal the swing offset), nor a pitch about the boom
  axis (it equals the boom IMU's offset): the poses see the camera's roll and its horizontal shift.
- ``prior``: the survey's points against the LiDAR prior, a robust fit of the height difference over
  the prior's observed cells: its tilt along the boom (the mount's pitch) and its vertical offset.
- ``stereo``: the right image's tracks against the epipolar lines of ``T_right_left``.

Every offset is in the cabin frame at the sweep's boom angle (x along the boom's heading, y left,
z up), rotations about the camera's centre, the shift that of the camera's centre, and says how
the camera sits relative to the rig (the correction the rig needs). Its sigma comes from the
sensors' stated accuracies (``ba.JOINT_SIGMAS_DEG``, the prior's cell sigmas, the tracks' sigma_px),
inflated by the fit's residual scatter when that exceeds them.

One module per job: :mod:`.records` (the settings, each reference's ``MountEstimate`` and the survey's
``MountCheck``), :mod:`.motion` (the offset as a rigid motion in the cabin frame, what the rig states of
it and what the poses can see), :mod:`.references` (what the survey gives the references: its poses from
the images alone, stereo pairs), :mod:`.fits` (the three references' fits), :mod:`.checks` (the
multi-view and single-view surveys' checks), :mod:`.refine` (the rig refined by the poses' estimates).
This package re-exports their public names.
"""

from __future__ import annotations

from .checks import check_pair, check_sweep
from .fits import PlacementNoise, epipolar_offset, placement_noise, poses_offset, prior_offset
from .motion import (
    boom_to_offset,
    mount_motion,
    mount_offset,
    observable_by_poses,
    rig_mount_covariance,
    rig_offset_covariance,
)
from .records import COMPONENTS, REFERENCES, MountCheck, MountCheckConfig, MountEstimate
from .references import sparse_stereo_pairs, stereo_pairs, visual_poses
from .refine import MountRefinement, offset_prior, refined_rig

__all__ = [
    "COMPONENTS",
    "REFERENCES",
    "MountCheck",
    "MountCheckConfig",
    "MountEstimate",
    "MountRefinement",
    "PlacementNoise",
    "boom_to_offset",
    "check_pair",
    "check_sweep",
    "epipolar_offset",
    "mount_motion",
    "mount_offset",
    "observable_by_poses",
    "offset_prior",
    "placement_noise",
    "poses_offset",
    "prior_offset",
    "refined_rig",
    "rig_mount_covariance",
    "rig_offset_covariance",
    "sparse_stereo_pairs",
    "stereo_pairs",
    "visual_poses",
]
