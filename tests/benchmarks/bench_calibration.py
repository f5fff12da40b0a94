"""Calibration accuracy on simulated captures with known truth: c2c, l2c, l2l, s2v.

Run: .venv/bin/python tests/benchmarks/bench_calibration.py [--preset standard|tiny] [--seed N]
Writes docs/benchmarks/calibration.md. Errors are against the simulator's true rig; gauge-free
quantities (see docs/calibration.md) are compared where the LiDAR data cannot fix a convention.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from inspect_cli.calibrate import board_planes, c2c, diff, l2c, l2l, s2v
from inspect_cli.calibrate.api import sweep_ground_scan
from inspect_cli.calibrate.board import load_board
from inspect_cli.geometry import invert, pose_error
from inspect_cli.io.tables import read_table
from inspect_cli.kinematics import Joints, T_vehicle_sensor, joints_from_readings
from inspect_cli.rig import save_rig
from inspect_cli.simulate import rigs
from inspect_cli.simulate.captures import CALIBRATION_BOOM_DEG, write_calibration_captures
from inspect_cli.simulate.run import _sensor_rig, config_for

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from l2l_compare import scene_forms  # noqa: E402  (the scene forms measured and not adopted)


def _joint(b_deg: float) -> Joints:
    z = np.zeros(1)
    return Joints(z, np.radians([b_deg]), z, z)


def _rel(rig, j, a: str, b: str) -> np.ndarray:
    return invert(T_vehicle_sensor(rig, j, a)[0]) @ T_vehicle_sensor(rig, j, b)[0]


def _sigma_position(cov: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    """1-sigma rotation (deg) and 1-sigma of the translation vector of ``T`` (m) from a left-perturbation covariance.

    ``T = exp([w, v]) T_hat`` moves the translation by ``w x t + v``: the translation error the table reports
    (the LiDAR's position in the camera frame) carries the rotation times the camera-LiDAR distance, which the
    ``v`` block alone (``Transform.sigma``) does not; for the cabin LiDAR 3.2 m away that is most of it.
    """
    t = T[:3, 3]
    A = np.concatenate([-np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]), np.eye(3)], axis=1)
    return float(np.degrees(np.sqrt(np.trace(cov[:3, :3])))), float(np.sqrt(np.trace(A @ cov @ A.T)))


def _scene_forms_not_adopted(fits: list, rig) -> dict:
    """``l2l_compare.scene_forms`` for ``T_lidar_cabin_lidar_boom`` from l2c's solved pairs (as l2c pairs them)."""
    fa = next(f for f in fits if f.result.lidar == "lidar_boom")
    fb = next(f for f in fits if f.result.lidar == "lidar_cabin" and f.result.camera == fa.result.camera)
    a, b, sig, scenes = l2c.lidar_pair_inputs(fa, fb, rig)
    bp = board_planes.solve_board_planes(*board_planes.shared_boards(a, b), sig)
    return scene_forms(bp, a, b, scenes, sig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="standard")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--root", default=None, help="Reuse/keep captures here.")
    ap.add_argument("--out", default=str(REPO / "docs" / "benchmarks" / "calibration.md"))
    args = ap.parse_args()
    root = Path(args.root or tempfile.mkdtemp(prefix="bench_calib_"))
    cfg = config_for("flat", args.preset, args.seed)
    rng = np.random.default_rng(args.seed)
    truth = _sensor_rig(rigs.true_rig(rng), cfg)
    nominal = _sensor_rig(rigs.nominal_rig(), cfg)
    t0 = time.perf_counter()
    if not (root / "calibration" / "boom_sweep" / "sweep.csv").is_file():
        write_calibration_captures(root, truth, args.preset, rng)
    t_gen = time.perf_counter() - t0
    cal = root / "calibration"
    board = load_board(cal / "board.yaml")
    rows: list[tuple[str, str, str, str]] = []  # (step, quantity, result, target)
    times = {}

    t0 = time.perf_counter()
    r1 = c2c.run(cal / "stereo", board, rig=nominal)
    times["c2c"] = time.perf_counter() - t0
    d = diff.diff_rigs(truth, r1.rig)
    e_rot = d.transform("T_right_left").rotation_deg
    e_base = abs(np.linalg.norm(r1.T_right_left.matrix[:3, 3]) - truth.baseline_m)
    e_f = max(c.focal_px for c in d.cameras)
    e_pp = max(c.principal_px for c in d.cameras)
    rows += [
        ("c2c", "stereo rotation error (deg)", f"{e_rot:.4f}", "< 0.02"),
        ("c2c", "baseline error (mm)", f"{e_base * 1000:.3f}", "< 0.1"),
        ("c2c", "focal error, worst camera (px)", f"{e_f:.3f}", "< 0.5"),
        ("c2c", "principal point error, worst camera (px)", f"{e_pp:.3f}", "-"),
        (
            "c2c",
            "reprojection RMS left / right / stereo (px)",
            f"{r1.cameras['left'].rms_px:.3f} / {r1.cameras['right'].rms_px:.3f} / {r1.stereo_rms_px:.3f}",
            "-",
        ),
    ]

    jc = _joint(CALIBRATION_BOOM_DEG)
    # Three l2c runs: the offset estimated (the default; target < 1 cm), the offset known (the rig carries
    # the true offsets, as for a LiDAR without one: the 0.7 cm case), the offset ignored (what an
    # unmodelled 2 cm offset costs; no target).
    known = replace(
        r1.rig,
        lidars={
            n: replace(lid, range_offset_m=truth.lidars[n].range_offset_m) for n, lid in r1.rig.lidars.items()
        },
    )
    not_adopted: dict = {}
    for tag, rig_in, est in (
        ("offset estimated", r1.rig, True),
        ("offset known", known, False),
        ("offset ignored", r1.rig, False),
    ):
        t0 = time.perf_counter()
        cfg_l2c = l2c.L2CConfig(estimate_range_offset=est)
        fits, warns = l2c.fit_pairs(cal / "lidar_camera", board, rig_in, config=cfg_l2c)
        r2x = l2c.result_from_fits(fits, warns, rig_in, cfg_l2c)
        times[f"l2c ({tag})"] = time.perf_counter() - t0
        if est:
            # The scene forms not adopted (open3d ICP, joint ICP, ground plane), from the same board points,
            # scenes and board-plane start as l2c's board-plane l2l.
            t0 = time.perf_counter()
            not_adopted = _scene_forms_not_adopted(fits, rig_in)
            times["l2l scene forms not adopted"] = time.perf_counter() - t0
        target = {"offset estimated": "< 0.2 / 1", "offset known": "< 0.2 / 0.7", "offset ignored": "-"}[tag]
        for p in r2x.pairs:
            T_t = _rel(truth, jc, p.camera, p.lidar)
            er, et = pose_error(p.transform.matrix, T_t)
            sr, st = _sigma_position(p.transform.covariance, p.transform.matrix)
            rows.append(
                ("l2c", f"{p.transform.name} ({tag}): error deg / cm", f"{er:.3f} / {et * 100:.2f}", target)
            )
            rows.append(
                (
                    "l2c",
                    f"{p.transform.name} ({tag}): reported 1-sigma deg / cm (ratio error/sigma)",
                    f"{sr:.3f} / {st * 100:.2f} ({er / sr:.1f}, {et / st:.1f})",
                    "ratio <= 2" if tag != "offset ignored" else "-",
                )
            )
            if est:
                rows.append(
                    (
                        "l2c",
                        f"{p.lidar} range offset est / true (cm)",
                        f"{p.range_offset_m * 100:.2f} +- {p.range_offset_sigma_m * 100:.2f} / {truth.lidars[p.lidar].range_offset_m * 100:.2f}",
                        "-",
                    )
                )
        if est:
            r2 = r2x
        if tag == "offset known":
            r2_known = r2x
    ll = r2.lidar_to_lidar.get("T_lidar_cabin_lidar_boom")
    if ll and ll["matrix"] is not None:
        T_t = _rel(truth, jc, "lidar_cabin", "lidar_boom")
        er, et = pose_error(np.array(ll["closed_form"]), T_t)
        rows.append(
            (
                "l2l",
                f"from {ll['planes']} board planes, closed form on the fitted planes: deg / cm",
                f"{er:.3f} / {et * 100:.2f}",
                "-",
            )
        )
        bp = ll["board_planes"]
        er, et = pose_error(np.array(bp["matrix"]), T_t)
        sg = bp["sigma"]
        rows.append(
            (
                "l2l",
                f"from {ll['planes']} board planes alone, joint planes + points: deg / cm (1-sigma)",
                f"{er:.3f} / {et * 100:.2f} ({np.linalg.norm(sg['rotation_deg']):.3f} / {np.linalg.norm(sg['translation_m']) * 100:.2f})",
                "< 0.15 / 0.6",
            )
        )
        sp = ll.get("scene_planes")
        if sp is not None:
            er, et = pose_error(np.array(sp["matrix"]), T_t)
            sg = sp["sigma"]
            o = sp["range_offset_m"]
            rows.append(
                (
                    "l2l",
                    f"board planes + the scene's {sp['patches']} planar patches (ground, wall, container, box faces), "
                    f"range residuals, both offsets estimated ({'default' if ll['method'] == 'scene_planes' else 'not used: ' + '; '.join(ll['warnings'])}): "
                    "deg / cm (1-sigma) (offsets boom / cabin cm)",
                    f"{er:.3f} / {et * 100:.2f} ({np.linalg.norm(sg['rotation_deg']):.3f} / {np.linalg.norm(sg['translation_m']) * 100:.2f}) "
                    f"({o[0] * 100:.2f} / {o[1] * 100:.2f}); {sp['seconds']:.1f} s",
                    "better than planes",
                )
            )
        lk = r2_known.lidar_to_lidar.get("T_lidar_cabin_lidar_boom")
        if lk and lk["matrix"] is not None:
            er, et = pose_error(np.array(lk["board_planes"]["matrix"]), T_t)
            rows.append(
                (
                    "l2l",
                    "board planes alone, with the true range offsets (the offset-known l2c run): deg / cm",
                    f"{er:.3f} / {et * 100:.2f}",
                    "-",
                )
            )
        er, et = pose_error(np.array(ll["via_camera"]), T_t)
        rows.append(
            ("l2l", "through the camera (two l2c results): deg / cm", f"{er:.3f} / {et * 100:.2f}", "-")
        )
        ji = not_adopted.get("scene_o3d_icp")
        if ji is not None:
            er, et = pose_error(np.array(ji["matrix"]), T_t)
            rows.append(
                (
                    "l2l",
                    "open3d point-to-plane ICP (Tukey kernel) on the scene, from the board-plane result, l2c's offsets: deg / cm",
                    f"{er:.3f} / {et * 100:.2f}",
                    "better than planes (not adopted)",
                )
            )
        js = not_adopted.get("scene_icp")
        if js is not None:
            er, et = pose_error(np.array(js["matrix"]), T_t)
            rows.append(
                (
                    "l2l",
                    "joint: board planes + the scene as ICP point-to-plane residuals "
                    f"(variance x {js['scene_inflation']:.1f}, from their autocorrelation in 1 m cells), l2c's offsets: deg / cm",
                    f"{er:.3f} / {et * 100:.2f}",
                    "better than planes (not adopted)",
                )
            )
        jg = not_adopted.get("scene_ground")
        if jg is not None:
            er, et = pose_error(np.array(jg["matrix"]), T_t)
            o = jg["range_offset_m"]
            rows.append(
                (
                    "l2l",
                    "joint: board planes + the ground alone as one more plane, range residuals, both offsets estimated: deg / cm (offsets boom / cabin cm)",
                    f"{er:.3f} / {et * 100:.2f} ({o[0] * 100:.2f} / {o[1] * 100:.2f})",
                    "-",
                )
            )

    t0 = time.perf_counter()
    r3 = l2l.run(cal / "boom_sweep", r2.rig)
    times["l2l"] = time.perf_counter() - t0
    true_b = read_table(root / "truth" / "calibration_sweep.csv", ("step", "boom_true_deg")).columns
    bt = dict(zip(true_b["step"].astype(int), true_b["boom_true_deg"], strict=True))
    e_icp, e_pl = [], []
    for s in r3.steps:
        Tt = _rel(truth, _joint(bt[s.step]), "lidar_cabin", "lidar_boom")
        e_icp.append(pose_error(s.T, Tt))
        if s.T_planes is not None:
            e_pl.append(pose_error(s.T_planes, Tt))
    e_icp = np.array(e_icp)
    ro = r3.extra.get("range_offsets")
    if ro is not None:
        for k, n in enumerate((r3.source, r3.target)):
            rows.append(
                (
                    "l2l",
                    f"{n} range offset from the sweep's planes est / true (cm){'' if ro['applied'] else ' (not applied)'}",
                    f"{r3.rig.lidars[n].range_offset_m * 100:.2f} +- {ro['sigma_m'][k] * 100:.2f} / {truth.lidars[n].range_offset_m * 100:.2f}",
                    "-",
                )
            )
    n_sc = sum(s.init.endswith("+scene-planes") for s in r3.steps)
    # The same sweep with ICP's transform at every step (the previous default; the sweep's offsets).
    t0 = time.perf_counter()
    r3i = l2l.run(cal / "boom_sweep", r2.rig, config=l2l.L2LConfig(scene_transform=False))
    times["l2l (ICP only)"] = time.perf_counter() - t0
    e_i = np.array(
        [pose_error(s.T, _rel(truth, _joint(bt[s.step]), "lidar_cabin", "lidar_boom")) for s in r3i.steps]
    )
    rows.append(
        (
            "l2l",
            f"sweep, ICP at every step (the sweep's range offsets; previous default), {len(r3i.steps)} steps: median / max deg; median / max cm",
            f"{np.median(e_i[:, 0]):.3f} / {e_i[:, 0].max():.3f}; {np.median(e_i[:, 1]) * 100:.2f} / {e_i[:, 1].max() * 100:.2f}",
            "-",
        )
    )
    # The same sweep with l2c's offsets (the scene's not estimated): what the sweep's offsets change.
    t0 = time.perf_counter()
    r3b = l2l.run(
        cal / "boom_sweep", r2.rig, config=l2l.L2LConfig(scene_offsets=False, scene_transform=False)
    )
    times["l2l (l2c's offsets)"] = time.perf_counter() - t0
    e_b = np.array(
        [pose_error(s.T, _rel(truth, _joint(bt[s.step]), "lidar_cabin", "lidar_boom")) for s in r3b.steps]
    )
    rows.append(
        (
            "l2l",
            f"sweep, ICP with l2c's range offsets, {len(r3b.steps)} steps: median / max deg; median / max cm",
            f"{np.median(e_b[:, 0]):.3f} / {e_b[:, 0].max():.3f}; {np.median(e_b[:, 1]) * 100:.2f} / {e_b[:, 1].max() * 100:.2f}",
            "-",
        )
    )
    rows.append(
        (
            "l2l",
            f"sweep (default: each step from the scene's planar patches where they pin it, {n_sc} of {len(r3.steps)} steps, "
            f"else ICP; the sweep's range offsets): median / max deg",
            f"{np.median(e_icp[:, 0]):.3f} / {e_icp[:, 0].max():.3f}",
            "better than planes",
        )
    )
    rows.append(
        (
            "l2l",
            "sweep (default): median / max cm",
            f"{np.median(e_icp[:, 1]) * 100:.2f} / {e_icp[:, 1].max() * 100:.2f}",
            "-",
        )
    )
    if e_pl:
        e_pl = np.array(e_pl)
        rows.append(
            (
                "l2l",
                f"sweep, closed form on each step's matched planes only ({len(e_pl)} steps usable): median deg / cm",
                f"{np.median(e_pl[:, 0]):.3f} / {np.median(e_pl[:, 1]) * 100:.2f}",
                "< 0.15 / 0.6",
            )
        )

    t0 = time.perf_counter()
    r4 = s2v.run(r3, r2.rig, sweep_ground_scan(cal / "boom_sweep", r2.rig, "lidar_cabin"))
    times["s2v"] = time.perf_counter() - t0
    T_c_lc = truth.T("T_cabin_lidar_cabin")
    a_true_lc = T_c_lc[:3, :3].T @ np.array(truth.boom_joint.axis_direction_cabin)
    e_ax = np.degrees(np.arccos(np.clip(abs(r4.axis_lidar_cabin @ a_true_lc), -1, 1)))
    q_t = np.array(truth.boom_joint.axis_point_cabin_m)
    p_lb = (np.eye(4) @ truth.T("T_boom_lidar_boom"))[:3, 3] + q_t  # boom frame origin on the axis, angle 0
    a_t = np.array(truth.boom_joint.axis_direction_cabin)
    v = p_lb - q_t
    r_true = np.linalg.norm(v - (v @ a_t) * a_t)
    a_est_c = np.array(r4.rig.boom_joint.axis_direction_cabin)
    e_ax_c = np.degrees(np.arccos(np.clip(a_est_c @ a_t, -1, 1)))
    rows += [
        ("s2v", "boom range in the sweep (deg)", f"{r4.boom_range_deg:.1f}", ">= 30"),
        (
            "s2v",
            "axis direction error in the cabin LiDAR frame (deg), reported 1-sigma",
            f"{e_ax:.3f} ({r4.axis_sigma_deg:.3f})",
            "< 0.25",
        ),
        ("s2v", "axis direction error in the cabin frame (deg; yaw is a CAD gauge)", f"{e_ax_c:.3f}", "-"),
        (
            "s2v",
            "r_l error (cm), reported 1-sigma",
            f"{abs(r4.r_l_m - r_true) * 100:.2f} ({r4.r_l_sigma_m * 100:.2f})",
            "< 1.2",
        ),
    ]
    for m in (0.0, 20.0, 40.0):
        jt = joints_from_readings(truth, 0, m, 0, 0)
        je = joints_from_readings(r4.rig, 0, m, 0, 0)
        er, et = pose_error(_rel(r4.rig, je, "lidar_cabin", "left"), _rel(truth, jt, "lidar_cabin", "left"))
        rows.append(
            (
                "s2v",
                f"T_lidar_cabin_left at IMU reading {m:.0f} deg: deg / cm",
                f"{er:.3f} / {et * 100:.2f}",
                "-",
            )
        )
        er, et = pose_error(
            _rel(r4.rig, je, "lidar_cabin", "lidar_boom"), _rel(truth, jt, "lidar_cabin", "lidar_boom")
        )
        rows.append(
            (
                "s2v",
                f"T_lidar_cabin_lidar_boom at IMU reading {m:.0f} deg: deg / cm",
                f"{er:.3f} / {et * 100:.2f}",
                "-",
            )
        )
    dd = diff.diff_rigs(truth, r4.rig)
    for n in ("T_boom_left", "T_boom_lidar_boom", "T_cabin_lidar_cabin"):
        t_ = dd.transform(n)
        rows.append(
            (
                "diff",
                f"{n} vs truth (deg / cm; includes the gauge)",
                f"{t_.rotation_deg:.3f} / {t_.translation_m * 100:.2f}",
                "-",
            )
        )
    save_rig(r4.rig, root / "calibrated_rig.yaml")

    lines = [
        "# Calibration benchmark (simulated captures)",
        "",
        f"Preset `{args.preset}`, seed {args.seed}: {len(r1.stereo_views)} stereo pairs, {len(r2.pairs[0].poses_used)} lidar_camera poses, "
        f"{len(r3.steps)} boom sweep steps; cameras {truth.cameras['left'].width}x{truth.cameras['left'].height}, LiDARs "
        f"{truth.lidars['lidar_boom'].beams} beams x {truth.lidars['lidar_boom'].azimuth_samples}, range noise "
        f"{truth.lidars['lidar_boom'].range_sigma_m * 100:.0f} cm, range offsets {truth.lidars['lidar_boom'].range_offset_m * 100:.1f} / "
        f"{truth.lidars['lidar_cabin'].range_offset_m * 100:.1f} cm, image noise 2 DN, boom IMU noise 0.1 deg.",
        "",
        "Reproduce: `.venv/bin/python tests/benchmarks/bench_calibration.py --preset "
        + args.preset
        + f" --seed {args.seed}`",
        "",
        "| step | quantity | result | target (issue 6) |",
        "|---|---|---|---|",
        *[f"| {a} | {b} | {c} | {d_} |" for a, b, c, d_ in rows],
        "",
        "Seconds (one run, shared 2-core machine): capture synthesis "
        + f"{t_gen:.0f}"
        + ", "
        + ", ".join(f"{k} {v:.1f}" for k, v in times.items())
        + ".",
        "",
        "Gauge: the cabin LiDAR's x, y and yaw in the cabin frame and the IMU offset cannot be observed from LiDAR data",
        "without swinging the cabin or a reference for boom angle zero; they keep their CAD values, so `T_cabin_lidar_cabin`,",
        "`T_boom_lidar_boom` and `T_boom_left` differ from the truth by the CAD error of those conventions (last rows) while",
        "every sensor-to-sensor transform at any boom reading (the `T_lidar_cabin_*` rows) is what the survey depends on.",
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"captures in {root}")


if __name__ == "__main__":
    main()
