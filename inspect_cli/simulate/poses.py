"""Poses as rows of the simulator's truth tables: translation, then the unit quaternion (w first)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

POSE_COLUMNS = ("tx_m", "ty_m", "tz_m", "qw", "qx", "qy", "qz")
"""Column suffixes of one pose in truth/poses.csv and truth/calibration_boards.csv."""


def pose_row(T: np.ndarray) -> list[float]:
    """The ``(4, 4)`` transform ``T`` as the seven values of ``POSE_COLUMNS``."""
    q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x y z w
    return [float(v) for v in (*T[:3, 3], q[3], q[0], q[1], q[2])]
