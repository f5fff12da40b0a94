"""Data passed between tracking and bundle adjustment (the contract of the survey's two halves).

Frames are indexed 0..F-1 in frames.csv order; cameras 0 = left, 1 = right. All 3D quantities are
in the vehicle frame (x forward, y left, z up, metres). Pixel coordinates are as measured in the
distorted image (pixel (0, 0) is the centre of the top-left pixel).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera


@dataclass(frozen=True)
class Observations:
    """M image measurements of P points."""

    point: np.ndarray
    """(M,) int64 index of the 3D point."""
    frame: np.ndarray
    """(M,) int64 frame index."""
    camera: np.ndarray
    """(M,) int8, 0 = left, 1 = right."""
    uv_px: np.ndarray
    """(M, 2) float64 measured pixel position."""
    sigma_px: np.ndarray
    """(M,) float64 1-sigma of the measurement (from the KLT's fit), pixels."""

    def __len__(self) -> int:
        return int(self.point.size)

    def subset(self, mask: np.ndarray) -> Observations:
        return Observations(
            self.point[mask], self.frame[mask], self.camera[mask], self.uv_px[mask], self.sigma_px[mask]
        )

    @staticmethod
    def concat(parts: list[Observations], point_offsets: list[int]) -> Observations:
        """The observations of several point sets in one, part ``i``'s point ids shifted by ``point_offsets[i]``."""
        return Observations(
            np.concatenate([o.point + k for o, k in zip(parts, point_offsets, strict=True)]),
            np.concatenate([o.frame for o in parts]),
            np.concatenate([o.camera for o in parts]),
            np.concatenate([o.uv_px for o in parts]),
            np.concatenate([o.sigma_px for o in parts]),
        )


@dataclass(frozen=True)
class BAProblem:
    """Everything bundle adjustment needs."""

    left: Camera
    right: Camera
    T_right_left: np.ndarray
    """(4, 4) stereo extrinsic from rig.yaml, p_right = T_right_left p_left."""
    T_vehicle_left_init: np.ndarray
    """(F, 4, 4) initial left-camera poses from the joint readings through the calibrated chain."""
    pose_prior_cov: np.ndarray
    """(F, 6, 6) covariance of each initial pose as a left perturbation [rotation vector (rad), translation (m)]
    of T_vehicle_left, propagated from the joint sensors' accuracies."""
    points_init: np.ndarray
    """(P, 3) initial points."""
    obs: Observations


@dataclass(frozen=True)
class BAResult:
    T_vehicle_left: np.ndarray
    """(F, 4, 4) refined poses."""
    points: np.ndarray
    """(P, 3) refined points."""
    point_cov: np.ndarray | None
    """(P, 3, 3) covariance of each point (from its own normal equations), or None."""
    inlier: np.ndarray
    """(M,) bool: observation kept by the robust loss / outlier gate."""
    rms_px: dict
    """Residual RMS in pixels per step, e.g. {'initial': .., 'poses': .., 'points': ..}."""
    seconds: dict
    """Wall time per step."""
    backend: str
    """'gtsam' or 'pycolmap' (or 'numpy' for the point-only step)."""
