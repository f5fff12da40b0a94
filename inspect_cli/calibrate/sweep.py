"""The boom sweep for L2L: its capture read with both LiDARs' range offsets removed, every step registered
from the kinematic start, each step's switch to the scene's planes, and the range offsets from the
sweep's shared planar patches.

The starting estimate of the first (lowest) step is the rig's kinematics at the IMU reading; later steps
start from the previous solution turned by the IMU's angle change about the rig's boom axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import InputDataError
from ..geometry import invert, make_T, pose_error, rot_axis_angle
from ..io.pcd import read_pcd
from ..io.tables import JOINT_COLUMNS, read_table
from ..progress import track
from ..rig import Rig
from .l2l_config import L2LConfig
from .patches import refine_scene_planes
from .registration import register


@dataclass(frozen=True)
class StepResult:
    step: int
    boom_reading_deg: float
    T_planes: np.ndarray | None
    """``T_lidar_cabin_lidar_boom`` from planes alone (None when the planes do not constrain it)."""
    T: np.ndarray
    """Final ``T_lidar_cabin_lidar_boom`` (after ICP)."""
    covariance: np.ndarray
    """6x6 left-perturbation covariance [rotvec rad, translation m] of ``T``."""
    planes_matched: int
    icp_rmse_m: float
    icp_fitness: float
    init: str
    """``rig``, ``previous`` or ``fpfh``."""


@dataclass(frozen=True)
class Sweep:
    """A boom sweep capture read for L2L: its rows and both LiDARs' scans, range offsets removed."""

    capture_dir: Path
    source: str
    """The LiDAR registered onto ``target`` (``T_<target>_<source>``)."""
    target: str
    columns: dict = field(repr=False)
    """``sweep.csv``'s columns (``step``, ``boom_deg``, ``scan_<lidar>``, joint readings)."""
    boom_deg: np.ndarray
    """Boom IMU reading of every row."""
    sigma_m: float
    """Range noise of the noisier LiDAR, at least 5 mm (sets the robust loss scales)."""
    offsets_m: dict[str, float]
    """Range offset removed from each LiDAR's points."""
    scans: dict = field(repr=False)
    """Row -> (source points, target points) ``(N, 3)`` in their own frames, lowest boom reading first."""

    def with_range_offsets(self, d_source_m: float, d_target_m: float) -> Sweep:
        """The sweep with ``d_source_m`` / ``d_target_m`` more range offset removed from the two LiDARs' points."""
        return replace(
            self,
            scans={
                k: (_shift_ranges(a, d_source_m), _shift_ranges(b, d_target_m))
                for k, (a, b) in self.scans.items()
            },
            offsets_m={
                self.source: self.offsets_m[self.source] + d_source_m,
                self.target: self.offsets_m[self.target] + d_target_m,
            },
        )


def read_sweep(capture_dir: Path, source: str, target: str) -> dict:
    """Columns of ``sweep.csv`` in a boom_sweep capture (``step``, ``scan_<source>``, ``scan_<target>``, ``boom_deg``)."""
    p = Path(capture_dir) / "sweep.csv"
    cols = ("step", f"scan_{source}", f"scan_{target}", "boom_deg")
    return read_table(p, cols, text=(f"scan_{source}", f"scan_{target}")).columns


def sweep_points(path: Path, offset_m: float) -> np.ndarray:
    """The points ``(N, 3)`` of a PCD scan with the LiDAR's range offset ``offset_m`` removed."""
    d = read_pcd(path)
    P = np.stack([d["x"], d["y"], d["z"]], axis=1)
    r = np.linalg.norm(P, axis=1, keepdims=True)
    # True range = measured range - offset (the offset was estimated by l2c or is in the rig's LiDAR spec).
    return P * (1.0 - offset_m / np.maximum(r, 1e-9))


def _shift_ranges(P: np.ndarray, d_m: float) -> np.ndarray:
    """Points ``(N, 3)`` with ``d_m`` more range offset removed (true range = range - d_m)."""
    return P * (1.0 - d_m / np.maximum(np.linalg.norm(P, axis=1, keepdims=True), 1e-9))


def load_sweep(capture_dir: str | Path, rig: Rig, source: str, target: str) -> Sweep:
    """Read a boom_sweep capture: ``sweep.csv`` and every step's two scans, the rig's range offsets removed."""
    capture_dir = Path(capture_dir)
    cols = read_sweep(capture_dir, source, target)
    for s in (source, target):
        if s not in rig.lidars:
            raise InputDataError(f"rig '{rig.name}' has no lidar '{s}'")
    n = len(cols["step"])
    if n < 1:
        raise InputDataError(f"{capture_dir}/sweep.csv has no rows")
    boom = np.asarray(cols["boom_deg"], float)
    sig = max(rig.lidars[source].range_sigma_m, rig.lidars[target].range_sigma_m, 0.005)
    offsets = {source: rig.lidars[source].range_offset_m, target: rig.lidars[target].range_offset_m}
    scans = {}
    for i in track(np.argsort(boom), "l2l: reading the boom sweep's scans"):
        fs, ft = capture_dir / cols[f"scan_{source}"][i], capture_dir / cols[f"scan_{target}"][i]
        for f in (fs, ft):
            if not f.is_file():
                raise InputDataError(f"LiDAR scan missing for sweep step {int(cols['step'][i])}: {f}")
        scans[i] = (sweep_points(fs, offsets[source]), sweep_points(ft, offsets[target]))
    return Sweep(capture_dir, source, target, cols, boom, sig, offsets, scans)


def register_sweep(
    sweep: Sweep, rig: Rig, cfg: L2LConfig, starts: list[StepResult] | None = None
) -> list[StepResult]:
    """Register every step, lowest boom reading first; ``starts``: a previous pass's results to start from."""
    from ..kinematics import T_vehicle_sensor, joints_from_readings, link_poses

    cols, boom, source, target = sweep.columns, sweep.boom_deg, sweep.source, sweep.target
    axis = np.array(rig.boom_joint.axis_direction_cabin)
    prev_by_step = {s.step: s for s in starts} if starts else {}
    steps: list[StepResult] = []
    prev = None
    items = sweep.scans.items()
    for i, (Ps, Pt) in track(items, "l2l: registering the boom sweep", total=len(items)):
        step = int(cols["step"][i])
        if step in prev_by_step:
            T0, init = prev_by_step[step].T, prev_by_step[step].init
        elif prev is None:
            rd = {c: (float(cols[c][i]) if c in cols else 0.0) for c in JOINT_COLUMNS}
            j = joints_from_readings(rig, *(rd[c] for c in JOINT_COLUMNS))
            T0 = invert(T_vehicle_sensor(rig, j, target)[0]) @ T_vehicle_sensor(rig, j, source)[0]
            init = "rig"
        else:
            rd = {c: (float(cols[c][i]) if c in cols else 0.0) for c in JOINT_COLUMNS}
            j = joints_from_readings(rig, *(rd[c] for c in JOINT_COLUMNS))
            # Previous solution turned by the IMU's angle change about the rig's boom axis (in the target frame).
            T_cabin_tgt = invert(link_poses(rig, j)["cabin"][0]) @ T_vehicle_sensor(rig, j, target)[0]
            T_bj = make_T(np.eye(3), rig.boom_joint.axis_point_cabin_m)
            dR = make_T(rot_axis_angle(axis, np.radians(boom[i] - prev[0])), np.zeros(3))
            G = invert(T_cabin_tgt) @ T_bj @ dR @ invert(T_bj) @ T_cabin_tgt
            T0 = G @ prev[1]
            init = "previous"
        Tp, T, cov, nm, rmse, fit, how = register(Ps, Pt, T0, cfg, sweep.sigma_m, init)
        steps.append(StepResult(step, float(boom[i]), Tp, T, cov, nm, rmse, fit, how))
        prev = (boom[i], T)
    return steps


def scene_transform_steps(
    steps: list[StepResult], scans: dict, cfg: L2LConfig, sigma_m: float
) -> list[StepResult]:
    """Steps whose transform the scene's planar patches pin (see ``L2LConfig.scene_transform``) take it.

    ``scans`` in the order of ``steps`` (lowest boom reading first), range offsets applied. A step keeps
    ICP's result when the patches' normals do not span 3D, their 1-sigma is above the configured bounds,
    or the result is further than ``max_icp_jump`` from ICP's.
    """
    out = []
    pairs = list(zip(steps, scans.values(), strict=True))
    for s, (Ps, Pt) in track(pairs, "l2l: the scene's planes per step", total=len(pairs)):
        r = refine_scene_planes(Ps, Pt, s.T, cfg, sigma_m)
        if r is not None:
            T, cov = r[0], r[1]
            s_rot = float(np.degrees(np.sqrt(np.trace(cov[:3, :3]))))
            s_tr = float(np.sqrt(np.trace(cov[3:, 3:])))
            dr, dt = pose_error(T, s.T)
            if (
                s_rot <= cfg.scene_transform_max_sigma_deg
                and s_tr <= cfg.scene_transform_max_sigma_m
                and dr <= cfg.max_icp_jump_deg
                and dt <= cfg.max_icp_jump_m
            ):
                s = replace(s, T=T, covariance=cov, init=s.init + "+scene-planes")
        out.append(s)
    return out


def sweep_range_offsets(steps: list[StepResult], scans: dict, cfg: L2LConfig, sigma_m: float) -> dict | None:
    """Range offset corrections of the source and target LiDAR from the sweep's planar patches.

    On ``scene_offset_steps`` evenly spread steps, :func:`refine_scene_planes` with the offsets free, from
    the step's ICP result; the per-step estimates are averaged. The 1-sigma is the larger of the formal
    one of the mean and the steps' scatter (standard deviation). Not the scatter over sqrt(n): the steps see
    the same scene, patches and segmentation pattern, so their errors are not independent; on the standard
    simulated sweeps the error was 1.4-2.0x the scatter over sqrt(5) and 0.6-0.9x the scatter. None when no
    step has enough shared patches.
    """
    # ``scans`` was filled in the same order (lowest boom reading first) as ``steps``.
    pairs = list(zip(steps, scans.values(), strict=True))
    idx = np.unique(np.round(np.linspace(0, len(pairs) - 1, min(cfg.scene_offset_steps, len(pairs)))))
    est, sig = [], []
    for k in track(idx.astype(int), "l2l: range offsets from the sweep's planes"):
        s, (Ps, Pt) = pairs[k]
        r = refine_scene_planes(Ps, Pt, s.T, cfg, sigma_m, estimate_offsets=True)
        if r is not None:
            est.append(r[4])
            sig.append(r[5])
    if not est:
        return None
    E, S = np.array(est), np.array(sig)
    w = 1.0 / np.maximum(S, 1e-6) ** 2
    mean = (E * w).sum(axis=0) / w.sum(axis=0)
    formal = 1.0 / np.sqrt(w.sum(axis=0))
    scatter = E.std(axis=0, ddof=1) if len(E) > 1 else formal * np.inf
    return {
        "correction_m": [float(v) for v in mean],
        "sigma_m": [float(v) for v in np.maximum(formal, scatter)],
        "per_step_m": E.tolist(),
        "steps_used": len(E),
        "applied": False,
    }
