"""One line per step of `calibrate all`: its residual, how far it moved the rig, and whether the capture met
the guidance of docs/calibration.md (capture guidance) — what a user reads before trusting a new rig."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rig import Rig
from .diff import diff_rigs
from .s2v import mount_names

MIN_STEREO_PAIRS = 20
"""Capture guidance, stereo: 20+ pairs."""
MIN_POSES_NEAR = 40
"""Capture guidance, lidar_camera: 40+ poses for a LiDAR next to the camera ..."""
MIN_POSES_FAR = 60
"""... 60+ for a LiDAR 3 m or more from it."""
FAR_LIDAR_M = 3.0
MIN_SWEEP_STEPS = 6
"""Capture guidance, boom_sweep: 6-9 steps through >= 30 deg (s2v's own bound)."""


@dataclass(frozen=True)
class StepLine:
    """One calibrated transform of one step."""

    step: str
    """c2c, l2c, l2l or s2v."""
    name: str
    """The transform (``T_right_left``, ``T_left_lidar_boom``, ... as the rig names its sensors)."""
    residual: str
    """The step's fit residual with its unit (reprojection px, range residual or ICP m)."""
    change_deg: float
    """Rotation between the step's input rig and its result (NaN: not in the input rig)."""
    change_m: float
    """Translation between the step's input rig and its result (NaN: not in the input rig)."""
    verdict: str
    """``good``, or ``poor: <why>`` against the capture guidance."""

    def row(self) -> dict:
        return {
            "step": self.step,
            "name": self.name,
            "residual": self.residual,
            "change_deg": self.change_deg,
            "change_mm": 1000 * self.change_m,
            "verdict": self.verdict,
        }


def _change(before: Rig, after: Rig, name: str) -> tuple[float, float]:
    d = {t.name: t for t in diff_rigs(before, after).transforms}
    if name not in d:
        return float("nan"), float("nan")
    return d[name].rotation_deg, d[name].translation_m


def _verdict(reasons: list[str]) -> str:
    return "good" if not reasons else "poor: " + "; ".join(reasons)


def step_lines(nominal: Rig, c2c, l2c, l2l, s2v) -> list[StepLine]:
    """The lines of the results of `calibrate all`, each step compared with the rig it started from.

    A step the rig's sensors did not allow is None and has no line (calibrate/plan.py says why).
    """
    out: list[StepLine] = []
    if c2c is not None:
        out.append(_c2c_line(nominal, c2c))
    before = c2c.rig if c2c is not None else nominal
    if l2c is not None:
        out += _l2c_lines(before, l2c)
        before = l2c.rig
    if l2l is not None:
        out.append(_l2l_line(l2l))
    if s2v is not None:
        out += _s2v_lines(before, s2v)
    return out


def _c2c_line(nominal: Rig, c2c) -> StepLine:
    name = c2c.T_right_left.name
    n_pairs = len(c2c.stereo_views)
    why = [f"{n_pairs} stereo pairs (guidance 20+)"] if n_pairs < MIN_STEREO_PAIRS else []
    why += [w.split(":", 1)[-1].strip() for w in c2c.warnings][:2]
    return StepLine(
        "c2c", name, f"{c2c.stereo_rms_px:.3f} px", *_change(nominal, c2c.rig, name), _verdict(why)
    )


def _l2c_lines(before: Rig, l2c) -> list[StepLine]:
    out = []
    for p in l2c.pairs:
        far = float(np.linalg.norm(p.transform.matrix[:3, 3])) >= FAR_LIDAR_M
        need = MIN_POSES_FAR if far else MIN_POSES_NEAR
        why = [f"{len(p.poses_used)} board poses (guidance {need}+)"] if len(p.poses_used) < need else []
        d = p.offset_decision
        if d is not None and d["with_offset"]["sigma_m"] > 0.01:
            why.append(
                f"range offset +- {100 * d['with_offset']['sigma_m']:.1f} cm (kept "
                f"{100 * d['kept']['weight']:.0f} % of it)"
            )
        rd, rt = _change(before, l2c.rig, p.transform.name)
        out.append(StepLine("l2c", p.transform.name, f"{p.transform.rms:.4f} m", rd, rt, _verdict(why)))
    return out


def _l2l_line(l2l) -> StepLine:
    steps = l2l.steps
    n_scene = sum(s.init.endswith("+scene-planes") for s in steps)
    why = [f"{len(steps)} sweep steps (guidance 6-9)"] if len(steps) < MIN_SWEEP_STEPS else []
    if n_scene < len(steps):
        why.append(f"scene planes pin {n_scene} of {len(steps)} steps (vertical faces in view)")
    rmse = np.array([s.icp_rmse_m for s in steps], float)
    res = f"{np.sqrt(np.nanmean(rmse**2)):.4f} m ICP" if np.isfinite(rmse).any() else "-"
    return StepLine("l2l", f"T_{l2l.target}_{l2l.source}", res, float("nan"), float("nan"), _verdict(why))


def _s2v_lines(before: Rig, s2v) -> list[StepLine]:
    out = []
    why = [f"boom through {s2v.boom_range_deg:.0f} deg (guidance 30+)"] if s2v.boom_range_deg < 30 else []
    for name in mount_names(s2v.rig):
        if name in s2v.rig.transforms:
            res = f"{s2v.rms_rot_deg:.3f} deg, {s2v.rms_trans_m:.4f} m"
            out.append(StepLine("s2v", name, res, *_change(before, s2v.rig, name), _verdict(why)))
    return out
