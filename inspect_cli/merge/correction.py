"""A station's rigid correction: a horizontal shift, a vertical shift and a turn about its centre.

``theta = (dx, dy, dz, dyaw)``: site units and radians, ``dyaw`` counter-clockwise seen from above
(about +z; a grid azimuth changes by ``-dyaw``, see :func:`heading_deg`). The correction moves the
station's surveyed points ``p`` to

    C(p) = R(dyaw) (p_xy - c) + c + (dx, dy),    z + dz

with ``c`` the station's centre. The turn is about the vertical, so heights are untouched by it, and the
corrected surface at a site point ``q`` is the surveyed one at ``u = C^-1(q)``: ``z'(q) = z(u) + dz``.
"""

from __future__ import annotations

import numpy as np


def rotate_xy(xy: np.ndarray, angle_rad: float) -> np.ndarray:
    """Points ``(N, 2)`` turned counter-clockwise by ``angle_rad`` about the origin."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1)


def apply(theta: np.ndarray, centre_xy: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``C(p)`` of points ``(N, 3)`` (float64, site units)."""
    p = np.asarray(p, np.float64)
    out = np.empty_like(p)
    out[:, :2] = rotate_xy(p[:, :2] - centre_xy, theta[3]) + centre_xy + theta[:2]
    out[:, 2] = p[:, 2] + theta[2]
    return out


def source_xy(theta: np.ndarray, centre_xy: np.ndarray, q_xy: np.ndarray) -> np.ndarray:
    """``u = C^-1(q)`` horizontally: where in the surveyed DEM the corrected surface at ``q`` ``(N, 2)`` is."""
    return rotate_xy(np.asarray(q_xy, np.float64) - centre_xy - theta[:2], -theta[3]) + centre_xy


def heading_deg(dyaw_rad):
    """A turn about +z as the change of grid azimuth it makes (clockwise from grid north), degrees."""
    return -np.degrees(dyaw_rad)


def to_report_units(theta: np.ndarray, metres_per_unit: float, metres_per_vertical_unit: float) -> np.ndarray:
    """``(..., 4)`` site units and radians to metres and degrees of heading (azimuth convention)."""
    scale = np.array([metres_per_unit, metres_per_unit, metres_per_vertical_unit, 1.0])
    out = np.asarray(theta, np.float64) * scale
    out[..., 3] = heading_deg(np.asarray(theta, np.float64)[..., 3])
    return out
