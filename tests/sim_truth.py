"""Helpers that read a simulated site's truth (imported by tests as ``from sim_truth import ...``)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from inspect_cli.geometry import make_T
from inspect_cli.io.tables import read_table


def truth_poses(site) -> tuple[np.ndarray, np.ndarray]:
    """(F, 4, 4) true ``T_vehicle_left`` and ``T_vehicle_right`` of every frame of a simulated site."""
    t = read_table(site / "truth" / "poses.csv", ("frame",))

    def stack(p):
        q = np.stack([t[f"{p}_q{c}"] for c in "xyzw"], axis=1)
        return make_T(Rotation.from_quat(q).as_matrix(), np.stack([t[f"{p}_t{c}_m"] for c in "xyz"], axis=1))

    return stack("left"), stack("right")
