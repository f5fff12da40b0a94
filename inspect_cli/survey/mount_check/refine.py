"""Refining the rig by the mount check: the poses' estimates applied to ``T_boom_left``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...geometry import invert
from ...io.dem import Dem
from ...rig import Rig, Transform
from .motion import cabin_geometry, mount_motion


@dataclass(frozen=True)
class MountRefinement:
    """The rig corrected by what the poses saw, and the survey it first gave."""

    rig: Rig
    """The rig with ``T_boom_left`` moved by ``applied`` (everything else as it was)."""
    applied: dict
    """``roll_deg``, ``x_m``, ``y_m``: the poses' estimates applied (their pitch, yaw and vertical
    shift cannot be seen by them and stay as the rig had them)."""
    before: Dem
    """The first survey's DEM, with the rig as given."""
    area_before_m2: float
    """Its area."""
    check_before: dict
    """Its ``mount_check``."""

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


def refined_rig(rig: Rig, check: dict, boom_deg: float) -> tuple[Rig, dict]:
    """``rig`` with ``T_boom_left`` moved by the poses' estimates of ``check`` (``MountCheck.to_dict``).

    Only what the poses see (roll, horizontal shift, in the cabin frame at ``boom_deg``) is applied;
    without poses' estimates (a single pair, under three frames) the rig comes back as it was."""
    est = {e["name"]: e["value"] for e in check["estimates"] if e["reference"] == "poses"}
    if not est:
        return rig, {}
    T_cb, c, _ = cabin_geometry(rig, boom_deg)
    d = np.r_[math.radians(est["roll_deg"]), 0.0, 0.0, est["x_m"], est["y_m"], 0.0]
    X = invert(T_cb) @ mount_motion(d, c) @ T_cb @ rig.T("T_boom_left")
    tr = rig.transforms["T_boom_left"]
    moved = Transform(tr.name, X, tr.covariance, tr.rms, tr.rms_unit, "survey")
    return rig.with_transform(moved), {k: est[k] for k in ("roll_deg", "x_m", "y_m")}
