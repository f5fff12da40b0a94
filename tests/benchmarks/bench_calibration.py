"""Calibration accuracy on simulated captures with known truth: c2c, l2c, l2l, s2v.

Run: .venv/bin/python tests/benchmarks/bench_calibration.py [--preset standard|tiny] [--seeds 1 2]
Writes docs/benchmarks/calibration.md: one table per seed, and which targets each seed meets. Errors are
against the simulator's true rig (the site's truth/rig.yaml); gauge-free quantities (see docs/calibration.md)
are compared where the LiDAR data cannot fix a convention.

The captures are those of a simulated site, ``inspect simulate --scene flat --preset P --seed N``
(sites.py: made once under the sites root, reused): the calibration site with vertical structure
(a wall, a container, a box) that every simulated site carries. The calibrated rig of each seed is
written to WORK/<site>/calibrated_rig.yaml, never into the site.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from sites import SiteSpec, add_sites_argument, provenance_path, provision_all, sites_root
from stamp import header, stamped

from inspect_cli.calibrate import board_planes, c2c, diff, l2c, l2l, s2v
from inspect_cli.calibrate.api import sweep_ground_scan
from inspect_cli.calibrate.board import load_board
from inspect_cli.geometry import invert, pose_error
from inspect_cli.io.tables import read_table
from inspect_cli.kinematics import Joints, T_vehicle_sensor, joints_from_readings
from inspect_cli.rig import load_rig, save_rig
from inspect_cli.simulate.captures import BOOM_IMU_SIGMA_DEG, CALIBRATION_BOOM_DEG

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


def measure(site: Path, work: Path) -> dict:
    """c2c, l2c (three ways), l2l (the default and the compared forms) and s2v on the captures of ``site``.

    Returns the table rows (step, quantity, result, target), the seconds per step and what the captures hold.
    """
    truth = load_rig(site / "truth" / "rig.yaml")
    nominal = load_rig(site / "rig.yaml")
    cal = site / "calibration"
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
    true_b = read_table(site / "truth" / "calibration_sweep.csv", ("step", "boom_true_deg")).columns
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
    work.mkdir(parents=True, exist_ok=True)
    save_rig(r4.rig, work / "calibrated_rig.yaml")
    lb, lc = truth.lidars["lidar_boom"], truth.lidars["lidar_cabin"]
    return {
        "rows": rows,
        "times": times,
        "captures": {
            "stereo_pairs": len(r1.stereo_views),
            "lidar_camera_poses": len(r2.pairs[0].poses_used),
            "sweep_steps": len(r3.steps),
            "camera": f"{truth.cameras['left'].width}x{truth.cameras['left'].height}",
            "lidar": f"{lb.beams} beams x {lb.azimuth_samples}",
            "range_sigma_cm": lb.range_sigma_m * 100,
            "range_offsets_cm": (lb.range_offset_m * 100, lc.range_offset_m * 100),
        },
    }


_NUM = re.compile(r"-?\d+(?:\.\d+)?")


def target_met(result: str, target: str, planes_deg: float | None) -> bool | None:
    """Whether a row's result meets its target column; None where the target is not a number to check.

    ``< a / b`` compares the result's leading figures ``x / y`` one by one; ``ratio <= r`` the pair in
    parentheses; ``>= a`` the leading figure; ``better than planes`` the leading figure (rotation, deg)
    against ``planes_deg``, the board-plane l2l rotation error of the same seed.
    """
    lead = result.split(" (")[0].split(";")[0]
    vals = [float(v) for v in _NUM.findall(lead)]
    if target.startswith("<"):
        lim = [float(v) for v in _NUM.findall(target)]
        return bool(len(vals) >= len(lim) and all(abs(v) < t for v, t in zip(vals, lim, strict=False)))
    if target.startswith(">="):
        return bool(vals) and vals[0] >= float(_NUM.findall(target)[0])
    if target.startswith("ratio <="):
        m = re.search(r"\(([-\d.]+), ([-\d.]+)\)", result)
        return None if m is None else max(float(m[1]), float(m[2])) <= float(_NUM.findall(target)[0])
    if target.startswith("better than planes") and planes_deg is not None and vals:
        return vals[0] < planes_deg
    return None


def _planes_deg(rows) -> float | None:
    for _, q, res, _ in rows:
        if "board planes alone, joint planes + points" in q:
            return float(_NUM.findall(res)[0])
    return None


def write_md(results: dict, preset: str, out: Path, head: str) -> None:
    """One table per seed, then the targets each seed meets and misses (from the rows' own figures)."""
    seeds = sorted(results)
    lines = stamped("## Calibration (simulated captures)", head) + [
        f"Preset `{preset}`, seeds {', '.join(map(str, seeds))}: the captures of the simulated site "
        f"`inspect simulate --scene flat --preset {preset} --seed N` (a wall, a container and a box stand in both "
        "LiDAR captures: docs/calibration.md, Files), one run per seed.",
        "",
        f"Reproduce: `.venv/bin/python tests/benchmarks/bench_calibration.py --preset {preset} --seeds "
        + " ".join(map(str, seeds))
        + "`",
        "",
    ]
    summary = []
    for seed in seeds:
        r = results[seed]
        c = r["captures"]
        lines += [
            f"### Seed {seed}",
            "",
            f"Site `{r['site']}` ({r['site_note']}): {c['stereo_pairs']} stereo pairs, {c['lidar_camera_poses']} "
            f"lidar_camera poses, {c['sweep_steps']} boom sweep steps; cameras {c['camera']}, LiDARs {c['lidar']}, "
            f"range noise {c['range_sigma_cm']:.0f} cm, range offsets {c['range_offsets_cm'][0]:.1f} / "
            f"{c['range_offsets_cm'][1]:.1f} cm, boom IMU noise {BOOM_IMU_SIGMA_DEG} deg.",
            "",
            "| step | quantity | result | target (issue 6) |",
            "|---|---|---|---|",
            *[f"| {a} | {b} | {c_} | {d_} |" for a, b, c_, d_ in r["rows"]],
            "",
            "Seconds (one run on a shared machine; its load is in the stamp above): "
            + ", ".join(f"{k} {v:.1f}" for k, v in r["times"].items())
            + ".",
            "",
        ]
        pd = _planes_deg(r["rows"])
        checked = [(q, res, t, target_met(res, t, pd)) for _, q, res, t in r["rows"]]
        checked = [x for x in checked if x[3] is not None]
        missed = [f"{q}: {res} against {t}" for q, res, t, ok in checked if not ok]
        summary.append(
            f"- seed {seed}: {len(checked) - len(missed)} of {len(checked)} numeric targets met"
            + ("." if not missed else "; missed: " + "; ".join(missed) + ".")
        )
    lines += [
        "### Targets",
        "",
        "Rows whose target is a number, checked against their result (`better than planes`: the rotation error",
        "against the board-plane l2l row's of the same seed):",
        "",
        *summary,
        "",
        "`l2c (offset estimated)` includes the compare-only scene forms (`L2CConfig(l2l_scene_compare=True)`: open3d",
        "ICP, the joint ICP cost, the ground plane); the default scene-plane refinement is the seconds in its row. The",
        'open3d ICP variants tried against the planes (none adopted) are in docs/calibration.md, l2l, "open3d ICP variants".',
        "",
        "Gauge: the cabin LiDAR's x, y and yaw in the cabin frame and the IMU offset cannot be observed from LiDAR data",
        "without swinging the cabin or a reference for boom angle zero; they keep their CAD values, so `T_cabin_lidar_cabin`,",
        "`T_boom_lidar_boom` and `T_boom_left` differ from the truth by the CAD error of those conventions (last rows) while",
        "every sensor-to-sensor transform at any boom reading (the `T_lidar_cabin_*` rows) is what the survey depends on.",
    ]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")


def _site_note(root: Path, spec: SiteSpec) -> str:
    """How the site came to be, from its provenance file (sites.py)."""
    import json

    prov = json.loads(provenance_path(root, spec).read_text())
    made = prov.get("made")
    if made:
        return f"simulated in {made['seconds']:.0f} s at commit {made['commit']}, {made['date']}"
    return f"adopted {prov.get('adopted', '')}".strip()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="standard", choices=["tiny", "standard"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument(
        "--work", type=Path, default=None, help="Calibrated rigs go here (default SITES/bench-calibration)."
    )
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "benchmarks" / "calibration.md")
    add_sites_argument(ap)
    a = ap.parse_args()
    root = sites_root(a.sites)
    work = a.work or root / "bench-calibration"
    specs = [SiteSpec("flat", a.preset, s) for s in a.seeds]
    if a.dry_run:
        provision_all(specs, root, dry_run=True)
        print(f"write {a.out}")
        return 0
    head = header()
    sites = provision_all(specs, root)
    results = {}
    for spec, site in sites.items():
        r = measure(site, work / spec.name)
        results[spec.seed] = {**r, "site": spec.name, "site_note": _site_note(root, spec)}
        write_md(results, a.preset, a.out, head)
    print(a.out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
