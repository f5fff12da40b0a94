"""S2V: the boom joint and every sensor's pose on its link, from L2L at several boom angles.

The boom LiDAR's pose in the cabin LiDAR's frame at boom reading ``m_i`` is
``T_i = G(m_i) C``: a rotation by ``m_i`` about the boom axis (a line: direction ``a``, point ``q``, in
the cabin LiDAR frame) applied to the pose ``C`` at reading 0. The axis comes in closed form from the
relative motions ``T_i T_0^-1`` (their rotation axes; the point from ``(I - R) q = t``), then a joint
least squares over ``a, q, C`` and a small correction of every IMU reading (prior: the IMU's 0.1 deg)
refines it. ``cv2.calibrateHandEye`` is not used: motions about one axis are degenerate for it.

What LiDAR data cannot observe is fixed by convention (see docs/calibration.md, "gauge"):
- the cabin frame's z is the ground normal seen by the cabin LiDAR (level ground), its height the
  cabin LiDAR's height above the ground; its yaw puts the boom axis's horizontal direction where the
  rig says (CAD: -y); the cabin LiDAR's x, y position in the cabin stays the rig's (CAD) value;
- the boom angle's zero is the IMU's: the IMU offset stays the rig's value; ``T_boom_lidar_boom``
  follows from it.
Every sensor pose relative to every other, and relative to the boom axis, is fully determined.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import CalibrationError
from ..geometry import from_rotvec, invert, make_T, rot_axis_angle, rotvec
from ..progress import stage
from ..rig import BoomJoint, Rig, Transform, save_rig, transform_name
from . import _report
from .l2l import L2LResult
from .l2l_config import L2LConfig
from .patches import extract_patches
from .repeatable import open3d_repeatable

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class S2VConfig:
    imu_sigma_deg: float = 0.1
    """Boom IMU reading noise (paper: 0.1 deg): prior on each step's angle correction."""
    rot_sigma_deg: float = 0.05
    """Expected L2L rotation error per step (weights the rotation residuals)."""
    trans_sigma_m: float = 0.004
    """Expected L2L translation error per step."""
    min_range_deg: float = 30.0
    """Warn when the boom readings span less than this."""


@dataclass(frozen=True)
class S2VResult:
    axis_lidar_cabin: np.ndarray
    """Boom axis unit direction in the cabin LiDAR frame."""
    point_lidar_cabin_m: np.ndarray
    """A point on the boom axis in the cabin LiDAR frame."""
    r_l_m: float
    """Distance from the boom axis to the boom LiDAR's origin."""
    r_l_sigma_m: float
    axis_sigma_deg: float
    C_lidar_cabin_lidar_boom: np.ndarray
    """``T_lidar_cabin_lidar_boom`` at boom reading 0."""
    step_corrections_deg: np.ndarray
    """Fitted correction of each step's IMU reading."""
    rms_rot_deg: float
    rms_trans_m: float
    boom_range_deg: float
    warnings: tuple[str, ...]
    rig: Rig
    rig_path: Path | None
    report_path: Path | None
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        bj = self.rig.boom_joint
        trs = {n: self.rig.transforms[n] for n in mount_names(self.rig) if n in self.rig.transforms}
        return {
            "boom_joint": {
                "axis_direction_cabin": list(bj.axis_direction_cabin),
                "axis_point_cabin_m": list(bj.axis_point_cabin_m),
                "imu_offset_deg": bj.imu_offset_deg,
                "axis_sigma_deg": self.axis_sigma_deg,
            },
            "r_l_m": self.r_l_m,
            "r_l_sigma_m": self.r_l_sigma_m,
            "boom_range_deg": self.boom_range_deg,
            "rms_rot_deg": self.rms_rot_deg,
            "rms_trans_m": self.rms_trans_m,
            "transforms": [
                {
                    "name": n,
                    "matrix": _report.mat_list(t.matrix),
                    "sigma": _report.sigma_summary(t.covariance),
                }
                for n, t in trs.items()
            ],
            "warnings": list(self.warnings),
            **self.extra,
            "rig": None if self.rig_path is None else str(self.rig_path),
            "report": None if self.report_path is None else str(self.report_path),
        }


def mount_names(rig: Rig) -> tuple[str, ...]:
    """The link transforms s2v solves: the boom LiDAR's, the cabin LiDAR's and the stereo reference camera's
    (``T_boom_lidar_boom``, ``T_cabin_lidar_cabin``, ``T_boom_left`` for a version-1 rig)."""
    boom, cabin = rig.lidar_on("boom"), rig.lidar_on("cabin")
    out = [transform_name("boom", boom)] if boom else []
    out += [transform_name("cabin", cabin)] if cabin else []
    ref = None if rig.stereo_pair is None else rig.stereo_pair[0]
    if ref is not None and rig.links.get(ref) is not None:
        out.append(transform_name(rig.links[ref], ref))
    return tuple(out)


def _rot_about_line(a: np.ndarray, q: np.ndarray, ang_rad: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)`` rotations by ``ang_rad`` about the line through ``q`` with direction ``a``."""
    R = rot_axis_angle(a, np.atleast_1d(ang_rad))
    t = q - np.einsum("nij,j->ni", R, q)
    return make_T(R, t)


def axis_closed_form(T: np.ndarray, boom_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis direction and a point from poses ``T (N, 4, 4)`` taken at readings ``boom_deg (N,)``."""
    i0 = int(np.argmin(boom_deg))
    M = T @ invert(T[i0])[None]
    dm = np.radians(boom_deg - boom_deg[i0])
    sel = np.abs(dm) > np.radians(2.0)
    if sel.sum() < 1:
        raise CalibrationError(
            "s2v: the boom moved less than 2 degrees in the sweep; raise it through 30+ degrees in steps"
        )
    rv = rotvec(M[sel, :3, :3])
    # Each relative rotation's axis, signed so that a positive reading change turns positively.
    a = np.sum(rv * np.sign(dm[sel])[:, None], axis=0)
    a /= np.linalg.norm(a)
    A = np.concatenate([np.eye(3)[None] - M[sel, :3, :3]]).reshape(-1, 3)
    b = M[sel, :3, 3].reshape(-1)
    q, *_ = np.linalg.lstsq(A, b, rcond=None)
    return a, q - (q @ a) * a


def _perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(a, h)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def fit_axis(T: np.ndarray, boom_deg: np.ndarray, cfg: S2VConfig):
    """Joint least squares: ``T_i = G(a, q, m_i + d_i) C``. Returns (a, q, C, d_deg, cov(a 2, q 2), rms_rot_deg, rms_trans_m)."""
    from scipy.optimize import least_squares

    a0, q0 = axis_closed_form(T, boom_deg)
    u1, u2 = _perp_basis(a0)
    m = np.radians(boom_deg)
    # C from the closed-form axis: each step rotated back to reading 0, averaged (first as start).
    C0 = invert(_rot_about_line(a0, q0, m[:1])[0]) @ T[0]
    n = len(T)
    sr, st, si = np.radians(cfg.rot_sigma_deg), cfg.trans_sigma_m, np.radians(cfg.imu_sigma_deg)

    def unpack(x):
        a = a0 + x[0] * u1 + x[1] * u2
        a /= np.linalg.norm(a)
        q = q0 + x[2] * u1 + x[3] * u2
        C = make_T(from_rotvec(x[4:7]) @ C0[:3, :3], from_rotvec(x[4:7]) @ C0[:3, 3] + x[7:10])
        return a, q, C, x[10:]

    def res(x):
        a, q, C, d = unpack(x)
        P = _rot_about_line(a, q, m + d) @ C[None]
        E = invert(P) @ T
        r_rot = rotvec(E[:, :3, :3]) / sr
        r_tr = (T[:, :3, 3] - P[:, :3, 3]) / st
        return np.concatenate([r_rot.ravel(), r_tr.ravel(), d / si])

    sol = least_squares(res, np.zeros(10 + n), method="lm", x_scale="jac")
    a, q, C, d = unpack(sol.x)
    J = sol.jac
    r = sol.fun
    dof = max(len(r) - len(sol.x), 1)
    s2 = max(float(r @ r) / dof, 1.0)  # never claim better than the assumed per-step errors
    cov = np.linalg.pinv(J.T @ J) * s2
    a_, q_, C_, _ = unpack(sol.x)
    P = _rot_about_line(a_, q_, m + d) @ C_[None]
    E = invert(P) @ T
    rms_rot = float(np.degrees(np.sqrt(np.mean(np.sum(rotvec(E[:, :3, :3]) ** 2, axis=1)))))
    rms_tr = float(np.sqrt(np.mean(np.sum((T[:, :3, 3] - P[:, :3, 3]) ** 2, axis=1))))
    return a, q, C, np.degrees(d), cov, rms_rot, rms_tr, (u1, u2)


def ground_plane(points: np.ndarray, up_guess: np.ndarray, sigma_m: float) -> tuple[np.ndarray, float]:
    """Unit normal (up) and offset ``n . p = d`` of the ground in a scan ``(N, 3)``: the largest plane within 25 deg of ``up_guess``."""
    with open3d_repeatable():  # RANSAC plane segmentation: same scan, same ground
        patches = extract_patches(points, L2LConfig(max_planes=6), sigma_m)
    for p in patches:
        if p.normal @ up_guess > np.cos(np.radians(25)):
            return p.normal, p.offset_m
    raise CalibrationError(
        "s2v: no ground plane in the cabin LiDAR's sweep scan (the machine must stand on level ground)"
    )


def _polar_frame(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.array([1.0, 0, 0])
    e1 = x - (x @ a) * a
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


def run(
    l2l_result: L2LResult,
    rig: Rig,
    ground_points_lidar_cabin: np.ndarray,
    out_rig: str | Path | None = None,
    report_dir: str | Path | None = None,
    config: S2VConfig = S2VConfig(),
) -> S2VResult:
    """Solve the boom joint and the sensor mounts.

    Parameters
    ----------
    l2l_result
        ``T_lidar_cabin_lidar_boom`` at every boom reading of the sweep.
    rig
        The rig after c2c and l2c (``T_left_lidar_boom`` is used for ``T_boom_left`` when present);
        its CAD values fix the gauge (see the module docstring).
    ground_points_lidar_cabin
        A cabin LiDAR scan ``(N, 3)`` (range offset removed) seeing the level ground around the machine.
    """
    # The mounts it solves: the sweep's boom LiDAR's and cabin LiDAR's (and the stereo reference camera's).
    rig.needs("s2v", lidars=2)
    lb, lc = l2l_result.source, l2l_result.target
    rig.needs("s2v", sensors=(lb, lc))
    T_cabin_lc_name, T_boom_lb_name = transform_name("cabin", lc), transform_name("boom", lb)
    ro = l2l_result.extra.get("range_offsets") or {}
    if ro.get("applied"):
        # l2l re-estimated the range offsets from the sweep's planes and registered with them: the rig
        # written here carries them, and the ground scan (read with the rig's offset) is shifted to match.
        lt = l2l_result.target
        dg = l2l_result.rig.lidars[lt].range_offset_m - rig.lidars[lt].range_offset_m
        g = np.asarray(ground_points_lidar_cabin, float)
        ground_points_lidar_cabin = g * (
            1.0 - dg / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)
        )
        rig = replace(
            rig,
            lidars={
                **rig.lidars,
                **{
                    n: replace(rig.lidars[n], range_offset_m=l2l_result.rig.lidars[n].range_offset_m)
                    for n in (l2l_result.source, lt)
                },
            },
        )
    steps = l2l_result.steps
    if len(steps) < 3:
        raise CalibrationError(
            f"s2v: {len(steps)} boom sweep step(s); need >= 3 (better 6+) boom angles over 30+ degrees"
        )
    T = np.array([s.T for s in steps])
    boom = np.array([s.boom_reading_deg for s in steps])
    warnings = []
    rng_deg = float(boom.max() - boom.min())
    if rng_deg < config.min_range_deg:
        warnings.append(
            f"s2v: the boom moved through only {rng_deg:.0f} deg; raise it through >= {config.min_range_deg:.0f} deg for an accurate axis"
        )
    with stage("s2v: the boom axis from the sweep's steps"):
        a, q, C, d_deg, cov, rms_rot, rms_tr, (u1, u2) = fit_axis(T, boom, config)
    axis_sigma_deg = float(np.degrees(np.sqrt(cov[0, 0] + cov[1, 1])))
    # r_l: distance of the boom LiDAR's origin from the axis (the same at every angle).
    v = C[:3, 3] - q
    perp = v - (v @ a) * a
    r_l = float(np.linalg.norm(perp))
    e = perp / r_l
    r_l_sigma = float(
        np.sqrt(max(e @ (cov[2, 2] * np.outer(u1, u1) + cov[3, 3] * np.outer(u2, u2)) @ e, 0.0))
    )

    # Gauge: cabin frame from the ground (z, height) and the CAD axis azimuth (yaw); x, y from CAD.
    R_c_lc_nom = rig.T_frames("cabin", lc)[:3, :3]
    up_guess = R_c_lc_nom.T @ np.array([0, 0, 1.0])
    with stage("s2v: the ground plane (gauge)"):
        n_g, d_g = ground_plane(
            ground_points_lidar_cabin, up_guess, max(rig.lidars[l2l_result.target].range_sigma_m, 0.005)
        )
    a_nom = np.array(rig.boom_joint.axis_direction_cabin)
    z = np.array([0, 0, 1.0])
    h_nom = a_nom - (a_nom @ z) * z
    h_nom /= np.linalg.norm(h_nom)
    h = a - (a @ n_g) * n_g
    h /= np.linalg.norm(h)
    F_c = np.stack([h_nom, np.cross(z, h_nom), z], axis=1)
    F_l = np.stack([h, np.cross(n_g, h), n_g], axis=1)
    R_lc_c = F_l @ F_c.T
    t_nom = rig.T_frames("cabin", lc)[:3, 3]
    T_c_lc = make_T(R_lc_c.T, np.array([t_nom[0], t_nom[1], -d_g]))
    a_c = R_lc_c.T @ a
    q_c = T_c_lc[:3, :3] @ q + T_c_lc[:3, 3]
    # The point on the axis at the CAD point's lateral position.
    y0 = rig.boom_joint.axis_point_cabin_m[1]
    q_c = q_c + a_c * ((y0 - q_c[1]) / a_c[1]) if abs(a_c[1]) > 0.5 else q_c
    off = rig.boom_joint.imu_offset_deg
    X0 = T_c_lc @ C  # T_cabin_lidar_boom at reading 0
    T_boom_lb = invert(make_T(rot_axis_angle(a_c, np.radians(off)), q_c)) @ X0
    # Covariances: C's block of the fit for the boom LiDAR; the cabin LiDAR's z/roll/pitch are tight
    # (the ground), its x, y and yaw are CAD values (a few cm / ~1 deg).
    cov_C = cov[4:10, 4:10]
    cov_lc = np.diag(
        [np.radians(0.05) ** 2, np.radians(0.05) ** 2, np.radians(1.0) ** 2, 0.03**2, 0.03**2, 0.005**2]
    )
    new = rig.with_transform(Transform(T_cabin_lc_name, T_c_lc, cov_lc, rms_tr, "m", "s2v", ("cabin", lc)))
    new = new.with_transform(Transform(T_boom_lb_name, T_boom_lb, cov_C, rms_tr, "m", "s2v", ("boom", lb)))
    extra = {}
    ref = rig.stereo_pair[0] if rig.stereo_pair is not None else None
    if ref is not None and rig.links.get(ref) == "boom" and transform_name(ref, lb) in rig.transforms:
        T_l_lb = rig.transforms[transform_name(ref, lb)]
        T_b_left = T_boom_lb @ invert(T_l_lb.matrix)
        covl = None if T_l_lb.covariance is None else cov_C + T_l_lb.covariance
        new = new.with_transform(
            Transform(transform_name("boom", ref), T_b_left, covl, None, None, "s2v", ("boom", ref))
        )
    elif ref is not None:
        warnings.append(
            f"s2v: rig has no {transform_name(ref, lb)} on the boom (run l2c first); "
            f"{transform_name(rig.links.get(ref, 'boom'), ref)} left as it was"
        )
    cov_joint = np.zeros((6, 6))
    cov_joint[:3, :3] = np.outer(u1, u1) * cov[0, 0] + np.outer(u2, u2) * cov[1, 1]
    cov_joint[3:, 3:] = np.outer(u1, u1) * cov[2, 2] + np.outer(u2, u2) * cov[3, 3]
    cov_joint[:3, :3] = R_lc_c.T @ cov_joint[:3, :3] @ R_lc_c
    cov_joint[3:, 3:] = R_lc_c.T @ cov_joint[3:, 3:] @ R_lc_c
    new = replace(
        new,
        boom_joint=BoomJoint(
            tuple(float(v) for v in q_c), tuple(float(v) for v in a_c), float(off), cov_joint, "s2v"
        ),
    )
    for w in warnings:
        log.warning(w)
    rig_path = save_rig(new, out_rig) if out_rig is not None else None
    res = S2VResult(
        a,
        q,
        r_l,
        r_l_sigma,
        axis_sigma_deg,
        C,
        d_deg,
        rms_rot,
        rms_tr,
        rng_deg,
        tuple(warnings),
        new,
        rig_path,
        None,
        extra,
    )
    if report_dir is not None:
        with stage("s2v: the report"):
            res = _write_report(res, steps, Path(report_dir))
    return res


def _write_report(res: S2VResult, steps, rd: Path) -> S2VResult:
    """``s2v_steps.png`` and ``s2v.json`` in ``rd``; the result with its report path."""
    rd.mkdir(parents=True, exist_ok=True)
    data = res.summary()
    data["steps"] = [
        {"step": s.step, "boom_deg": s.boom_reading_deg, "correction_deg": float(c)}
        for s, c in zip(steps, res.step_corrections_deg, strict=True)
    ]
    _report.plot_bars(
        rd / "s2v_steps.png",
        [f"{s.boom_reading_deg:.1f}" for s in steps],
        {"IMU correction (deg)": res.step_corrections_deg},
        "deg",
        "S2V fitted IMU correction per boom step",
    )
    return replace(res, report_path=_report.write_json(rd / "s2v.json", data))
