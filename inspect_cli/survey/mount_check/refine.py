"""Refining the rig by the mount check: what the poses see, weighed against what the rig states, applied to
``T_boom_left``.

A swing sweep measures the camera's roll and horizontal place in the cabin frame (the poses' estimates,
docs/mount_check.md) to millimetres. The rig states where the camera is too: its ``T_boom_left``
calibration (l2c, s2v) and the cabin frame it hangs in, whose x, y and level s2v keeps at CAD or fits from
the ground (``T_cabin_lidar_cabin``). The refinement is the update of that statement by the measurement
(a Kalman step in the offset's six components), so a well calibrated roll moves little and a CAD x, y
moves to what the sweep saw. A measurement the statement contradicts (beyond ``PRIOR_CONFLICT`` of its
chi-square: a knocked mount, a rig of another machine) drops the statement, and the poses decide alone.
The moved ``T_boom_left`` carries the posterior covariance of the whole offset; the error budget then
counts the cabin frame's level and x, y inside it (placement_budget.py).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from ...geometry import invert
from ...io.dem import Dem
from ...rig import Rig, Transform
from .motion import (
    REFINED_SOURCE,
    boom_to_offset,
    cabin_geometry,
    mount_motion,
    observable_by_poses,
    rig_offset_covariance,
)

log = logging.getLogger(__name__)

PRIOR_CONFLICT = 0.999
"""Chi-square quantile (3 degrees of freedom) beyond which the poses contradict the rig's statement."""


OBSERVED = (0, 3, 4)
"""The offset's components the poses estimate: roll, x, y (``COMPONENTS``)."""


@dataclass(frozen=True)
class MountRefinement:
    """The rig corrected by what the poses saw, and the survey it first gave."""

    rig: Rig
    """The rig with ``T_boom_left`` moved by ``applied`` (everything else as it was)."""
    applied: dict
    """The offset applied (``roll_deg`` ... ``z_m``, in the cabin frame at ``boom_deg``), the gain on each
    observed component, the prior's and the posterior's sigmas of the observed components, and whether the
    poses contradicted the rig (``conflict``)."""
    before: Dem
    """The first survey's DEM, with the rig as given."""
    area_before_m2: float
    """Its area."""
    check_before: dict
    """Its ``mount_check``."""
    with_control: bool = False
    """The second survey fits control points (the first does not)."""

    def describe(self) -> str:
        """``roll -0.02 deg, x +2.7 cm, y +5.3 cm (gains 0.41, 0.99, 0.99)`` for the log."""
        a = self.applied
        if not a:
            return "nothing (no poses' estimate)"
        if "kept" in a:
            chi2 = a.get("conflict", {}).get("chi2")
            return f"nothing: {a['kept']}" + (f" (chi-square {chi2:.1f})" if chi2 is not None else "")
        gains = ", ".join(f"{g:.2f}" for g in a["gain"].values())
        why = "" if a["conflict"]["prior_used"] else "; the rig's statement contradicted, not used"
        return (
            f"roll {a['roll_deg']:+.3f} deg, x {100 * a['x_m']:+.1f} cm, y {100 * a['y_m']:+.1f} cm "
            f"(gains {gains}{why})"
        )

    def summary(self, after: Dem, area_after_m2: float) -> dict:
        """survey.json's ``mount_refine``: what was applied and how much the DEM moved by it."""
        a = after.elevation
        if after.grid == self.before.grid:
            b = self.before.elevation
        else:  # another grid (a placement moved by control points): the first DEM at the second's cells
            b = self.before.grid.sample(self.before.elevation, *after.grid.centers())
        dz = (a - b)[np.isfinite(a) & np.isfinite(b)]
        return {
            "applied": self.applied,
            # The first survey had no control points: with them, the change holds their correction too.
            "dem_change_includes_control": self.with_control,
            "T_boom_left": self.rig.T("T_boom_left").tolist(),
            "dem_change_m": {
                "cells": int(dz.size),
                "median": float(np.median(dz)) if dz.size else None,
                "std": float(np.std(dz)) if dz.size else None,
                "max_abs": float(np.abs(dz).max()) if dz.size else None,
            },
            "area_m2": {"before": self.area_before_m2, "after": area_after_m2},
            "mount_check_before": self.check_before,
        }


def offset_prior(rig: Rig, boom_deg: float) -> np.ndarray:
    """``(6, 6)`` the refinement's prior of the camera's offset in the cabin frame (rad, m):
    ``motion.rig_offset_covariance`` with CAD sigmas where the rig states none."""
    return rig_offset_covariance(rig, boom_deg, cad=True)


def refined_rig(rig: Rig, check: dict, boom_deg: float, trust_poses: bool = True) -> tuple[Rig, dict]:
    """``rig`` with ``T_boom_left`` moved by the poses' estimates of ``check`` (``MountCheck.to_dict``),
    weighed against the rig's statement (:func:`offset_prior`).

    ``trust_poses``: where the poses contradict the statement, they decide alone (True, asked for), or the
    rig is kept as it was (False: a refinement nobody asked for does not move a mount the mount check says is
    knocked; its warning says to recalibrate).

    Returns the rig (unchanged without poses' estimates: a single pair, under three frames) and what was
    applied (``MountRefinement.applied``; ``{}`` without estimates, only ``conflict`` and ``kept`` when kept)."""
    est = {e["name"]: _number(e["value"]) for e in check["estimates"] if e["reference"] == "poses"}
    R = check.get("poses_covariance")
    if not est or R is None:
        return rig, {}
    # survey.json writes a NaN as null: both come back as NaN and end in the degenerate case below.
    z = np.array([math.radians(est["roll_deg"]), est["x_m"], est["y_m"]])
    R = np.array([[_number(v) for v in row] for row in R], float)
    T_cb, c, _ = cabin_geometry(rig, boom_deg)
    P = offset_prior(rig, boom_deg)
    # The poses see the offset less what a swing cannot show (``observable_by_poses``): their roll, x and y
    # are those components of the projected offset (a yaw of the camera about its centre shows as a y shift).
    H = observable_by_poses(rig, boom_deg)[list(OBSERVED)]
    S = H @ P @ H.T + R
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(S)) and np.all(np.linalg.eigvalsh(S) > 0)):
        # A degenerate poses' fit, or a rig covariance that is no covariance: nothing to weigh, nothing moves.
        log.warning(
            "refine mount: the poses' estimate or the rig's covariance is degenerate: the rig is kept"
        )
        return rig, {"kept": "degenerate estimate or covariance", "boom_deg": float(boom_deg)}
    chi2 = float(z @ np.linalg.solve(S, z))
    from scipy.stats import chi2 as chi2_dist

    bound = float(chi2_dist.ppf(PRIOR_CONFLICT, 3))
    conflict = chi2 > bound
    if conflict and not trust_poses:
        log.warning(
            "refine mount: the sweep's poses contradict the rig's stated camera mount (chi-square %.1f beyond "
            "its %g %% bound): the rig is kept as it was (see the mount check's warning)",
            chi2,
            100 * PRIOR_CONFLICT,
        )
        return rig, {
            "kept": "the poses contradict the rig's statement",
            "boom_deg": float(boom_deg),
            "conflict": {"chi2": chi2, "bound": bound, "prior_used": True},
        }
    if conflict:
        log.warning(
            "refine mount: the sweep's poses contradict the rig's stated camera mount (chi-square %.1f "
            "beyond its %g %% bound): the rig's statement is not used, the poses decide alone",
            chi2,
            100 * PRIOR_CONFLICT,
        )
        # The observed components free (a prior a hundred times wider than any mount error), the others kept:
        # roll, x and y of the offset are seen one to one (``observable_by_poses`` keeps them).
        B = np.zeros((6, 3))
        B[list(OBSERVED), [0, 1, 2]] = 1.0
        P = P + B @ np.diag([math.radians(10.0) ** 2, 1.0, 1.0]) @ B.T
        S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    d = K @ z
    post = P - K @ H @ P
    post = 0.5 * (post + post.T)
    X = invert(T_cb) @ mount_motion(d, c) @ T_cb @ rig.T("T_boom_left")
    Ji = np.linalg.inv(boom_to_offset(rig, boom_deg))
    tr = rig.transforms["T_boom_left"]
    moved = Transform(tr.name, X, Ji @ post @ Ji.T, tr.rms, tr.rms_unit, REFINED_SOURCE, tr.frames)
    names = ("roll_deg", "pitch_deg", "yaw_deg", "x_m", "y_m", "z_m")
    applied = {
        n: float(math.degrees(v) if i < 3 else v) for i, (n, v) in enumerate(zip(names, d, strict=True))
    }
    # Each observed component's share taken from the poses: its variance's reduction (1: the poses' alone).
    obs = list(OBSERVED)
    gain = 1.0 - np.diag(post)[obs] / np.maximum(np.diag(P)[obs], 1e-30)
    sig = {"prior": np.sqrt(np.diag(P)[obs]), "posterior": np.sqrt(np.clip(np.diag(post)[obs], 0, None))}
    for i, n in enumerate(names[j] for j in OBSERVED):
        applied.setdefault("gain", {})[n] = float(gain[i])
        for k, s in sig.items():
            applied.setdefault(f"{k}_sigma", {})[n] = float(math.degrees(s[i]) if i == 0 else s[i])
    applied["boom_deg"] = float(boom_deg)  # the cabin frame's boom reading the offset is expressed at
    applied["conflict"] = {"chi2": chi2, "bound": bound, "prior_used": not conflict}
    return rig.with_transform(moved), applied


def _number(v) -> float:
    """A figure read back from survey.json: null (a NaN written) as NaN."""
    return float("nan") if v is None else float(v)
