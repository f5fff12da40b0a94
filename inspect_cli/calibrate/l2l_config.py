"""The settings of L2L on a boom sweep (:func:`inspect_cli.calibrate.l2l.run`): patch extraction and
association, registration, and the scene refinements. Below every module that reads them (patches,
registration, sweep, l2l, s2v, board-plane l2l)."""

from __future__ import annotations

from dataclasses import dataclass

from .range_offset import DEFAULT_PRIOR_SIGMA_M


@dataclass(frozen=True)
class L2LConfig:
    voxel_m: float = 0.05
    """Voxel size for plane extraction, normals, FPFH and ICP."""
    max_planes: int = 10
    """Planes extracted per scan."""
    min_plane_points: int = 30
    """Fewest (voxelised) points of a planar patch."""
    match_angle_deg: float = 10.0
    """Largest normal angle between associated patches (covers the starting estimate's error)."""
    match_distance_m: float = 0.4
    """Largest plane offset difference between associated patches."""
    icp: bool = True
    """Refine the plane solution by point-to-plane ICP."""
    icp_max_distance_m: float = 0.15
    global_init: bool = False
    """Start from FPFH + RANSAC instead of the rig (no board, no usable planes, or a bad rig)."""
    max_condition: float = 10.0
    """Largest condition number of the matched normals for the plane solution to be used."""
    max_plane_jump_deg: float = 3.0
    max_plane_jump_m: float = 0.25
    """A plane solution further than this from the starting estimate is not used (ICP starts from the estimate)."""
    max_icp_jump_deg: float = 5.0
    max_icp_jump_m: float = 0.4
    """An ICP result further than this from its start is rejected (diverged on too sparse an overlap)."""
    scene_offsets: bool = True
    """Estimate both LiDARs' range offsets from the sweep's planar patches (transform, planes and offsets
    jointly on the range residuals), keep their MAP estimate under a prior at the rig's (l2c's) values
    (:mod:`~inspect_cli.calibrate.range_offset`), and run ICP again with them. Assumes the patches
    (ground, box faces, boards) are flat well under the range noise."""
    scene_offset_steps: int = 5
    """Sweep steps (evenly spread) used for the range offsets."""
    max_offset_sigma_m: float = 0.004
    """Warn when the sweep's 1-sigma on either range offset is above this (the MAP estimate is kept
    either way: near the rig's value when the sweep does not pin the offset)."""
    range_offset_prior_sigma_m: float = DEFAULT_PRIOR_SIGMA_M
    """1-sigma of each LiDAR's range offset about the rig's ``range_offset_m`` (its spec, or l2c's
    posterior when the rig comes from l2c: `calibrate all` passes that per LiDAR below)."""
    range_offset_prior_sigma_by_lidar_m: tuple[tuple[str, float], ...] = ()
    """``(lidar, sigma_m)`` pairs overriding ``range_offset_prior_sigma_m`` per LiDAR."""
    scene_max_planes: int = 20
    """RANSAC planes extracted from the merged scans for the scene refinement."""
    scene_max_points: int = 15000
    """Most points per patch and scan in the scene refinement (random subset)."""
    max_incidence_deg: float = 78.0
    """Rays meeting a scene patch more obliquely are not used in the scene refinement."""
    scene_min_points: int = 40
    """Fewest points of each scan on a scene patch."""
    scene_band_m: float = 0.03
    """Range band beyond 3.5 sigma about a patch's plane (covers the error of the transform it was found with)."""
    scene_transform: bool = True
    """Each step's final transform from the scene's planar patches (:func:`refine_scene_planes`: range
    residuals, one plane per patch, the range offsets as applied) instead of ICP's, when the patches pin it:
    its 1-sigma under ``scene_transform_max_sigma_deg`` / ``_m`` and within ``max_icp_jump`` of ICP's
    result. Needs vertical faces in several directions (a wall, a container: capture guidance); on
    ground and small boxes alone the patches leave yaw and lateral translation to 0.1-0.2 deg / 1-1.7 cm
    (1-sigma) and ICP is kept. On the simulated site with a wall: per-step median 0.008-0.013 deg /
    0.16-0.24 cm against ICP's 0.028-0.035 deg / 0.31-0.34 cm (docs/calibration.md, Accuracy)."""
    scene_transform_max_sigma_deg: float = 0.1
    scene_transform_max_sigma_m: float = 0.012
    """Bounds between the two kinds of scene measured (1-sigma per step): ground and small boxes only
    0.15-0.20 deg / 1.1-1.7 cm, where ICP is better (keep ICP); ground, wall, container and box 0.015-0.019
    deg / 0.22-0.28 cm at 64 beams and 0.044-0.058 deg / 0.72-0.86 cm at 16 beams (the tiny preset),
    where the scene's planes are 0.02-0.08 deg / 0.3-1.1 cm off and ICP 0.1-1.4 deg / 1.5-4.4 cm. The
    translation bound, 1.2 cm, leaves 40 % above the tiny preset's worst step (0.79-0.86 cm over three
    runs, open3d's RANSAC varying it) so that a pinned step is not sent back to ICP by chance; the
    flat site's steps stay rejected by the rotation bound."""
