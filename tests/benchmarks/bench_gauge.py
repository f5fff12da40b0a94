"""The gauge study (issue 19): what each gauge parameter of a calibrated rig carries of the as-is error.

`calibrate all` determines every sensor relative to every other; what it cannot observe is fixed by
convention (s2v's gauge, docs/calibration.md): the cabin frame's yaw (the boom axis's azimuth at its CAD
value) and the cabin LiDAR's x, y stay CAD; its roll, pitch and height come from the ground plane. The
survey adds the swing encoder's offset (CAD) and, placed by GNSS, the antenna mount (CAD). This script
surveys a georeferenced site (GNSS placement with the simulator's RTK noise) with the calibrated rig, then
with one gauge parameter at a time replaced by its true value, and with all of them; each survey is
evaluated as-is against truth/asbuilt.tif (median |error|, std, mean, cm) and by its aligned rotation
about z (deg). The cabin frame's correction ``D = T_cabin_lidar_cabin(true) T_cabin_lidar_cabin(cal)^-1``
is applied to the whole calibrated chain (boom axis, ``T_boom_*``), split into its yaw, its x, y and the
rest (roll, pitch, z). The boom IMU's offset is not varied: s2v's mounts follow from it, so replacing it
alone would only break the chain (docs/calibration.md).

    .venv/bin/python tests/benchmarks/bench_gauge.py [--preset tiny] [--seeds 2 3] [--work DIR]

Writes docs/benchmarks/gauge.md. The site and its calibration are made once under --work (at the tiny
preset a few minutes; at the standard preset a calibration takes ~15 min).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from stamp import header, stamped  # noqa: E402

from inspect_cli.geometry import make_T, rot_z  # noqa: E402
from inspect_cli.rig import BoomJoint, Rig, Transform, load_rig  # noqa: E402

OUT = ROOT / "docs" / "benchmarks" / "gauge.md"
ORIGIN = (674_000.0, 6_580_000.0, 30.0, 37.0)


def with_cabin_correction(rig: Rig, D: np.ndarray) -> Rig:
    """``rig`` with its cabin frame moved by ``D`` (4x4, cabin frame): every sensor in the cabin, the boom
    axis and the boom's mounts follow, so that ``T_cabin_sensor <- D T_cabin_sensor`` at any boom reading."""
    R, t = D[:3, :3], D[:3, 3]
    bj = rig.boom_joint
    joint = BoomJoint(
        tuple(float(v) for v in R @ np.asarray(bj.axis_point_cabin_m) + t),
        tuple(float(v) for v in R @ np.asarray(bj.axis_direction_cabin)),
        bj.imu_offset_deg,
        bj.covariance,
        bj.source,
    )
    tr = dict(rig.transforms)
    Rz = make_T(R, np.zeros(3))
    for name, x in rig.transforms.items():
        if name.startswith("T_boom_"):
            tr[name] = replace(x, matrix=Rz @ x.matrix)
        elif name == "T_cabin_lidar_cabin":
            tr[name] = replace(x, matrix=D @ x.matrix)
    return replace(rig, transforms=tr, boom_joint=joint)


def cabin_parts(cal: Rig, true: Rig) -> dict[str, np.ndarray]:
    """The cabin frame's correction split into yaw, x, y, and the rest (roll, pitch, z), each a 4x4."""
    D = true.T("T_cabin_lidar_cabin") @ np.linalg.inv(cal.T("T_cabin_lidar_cabin"))
    yaw = math.atan2(D[1, 0], D[0, 0])
    D_yaw = make_T(rot_z(yaw), np.zeros(3))
    D_xy = make_T(np.eye(3), np.r_[D[:2, 3], 0.0])
    D_rest = D @ np.linalg.inv(D_xy @ D_yaw)
    return {"all": D, "yaw": D_yaw, "xy": D_xy, "rest": D_rest}


def variants(cal: Rig, true: Rig) -> dict[str, tuple[Rig, str]]:
    """Name -> (rig, the true-minus-calibrated value it corrects)."""
    parts = cabin_parts(cal, true)
    rest_tilt = math.degrees(math.acos(max(-1.0, min(1.0, parts["rest"][2, 2]))))
    d_off = true.arm.swing_offset_deg - cal.arm.swing_offset_deg
    Tg_t, Tg_c = true.T("T_cabin_gnss"), cal.T("T_cabin_gnss")
    d_lever = (Tg_t[:3, 3] - Tg_c[:3, 3]) * 100
    d_hoff = math.degrees(math.atan2(Tg_t[1, 0], Tg_t[0, 0]) - math.atan2(Tg_c[1, 0], Tg_c[0, 0]))
    mount = cal.with_transform(Transform("T_cabin_gnss", Tg_t, source="truth"))
    everything = with_cabin_correction(mount, parts["all"])
    everything = replace(everything, arm=replace(everything.arm, swing_offset_deg=true.arm.swing_offset_deg))
    return {
        "calibrated (`calibrate all`)": (cal, "-"),
        "cabin frame yaw true": (
            with_cabin_correction(cal, parts["yaw"]),
            f"{math.degrees(math.atan2(parts['yaw'][1, 0], parts['yaw'][0, 0])):+.3f} deg",
        ),
        "cabin LiDAR x, y true": (
            with_cabin_correction(cal, parts["xy"]),
            f"{parts['xy'][0, 3] * 100:+.2f}, {parts['xy'][1, 3] * 100:+.2f} cm",
        ),
        "cabin frame roll, pitch, z true": (
            with_cabin_correction(cal, parts["rest"]),
            f"{rest_tilt:.3f} deg, {parts['rest'][2, 3] * 100:+.2f} cm",
        ),
        "swing offset true": (
            replace(cal, arm=replace(cal.arm, swing_offset_deg=true.arm.swing_offset_deg)),
            f"{d_off:+.3f} deg",
        ),
        "antenna mount true": (
            mount,
            f"lever {d_lever[0]:+.1f}, {d_lever[1]:+.1f}, {d_lever[2]:+.1f} cm, heading {d_hoff:+.3f} deg",
        ),
        "all of them true": (everything, "-"),
        "true rig (truth/rig.yaml)": (true, "-"),
    }


def study(site_dir: Path, w: Path, args) -> list[tuple]:
    """The site (simulated once), its calibration (once), its prior (once) and one survey per variant."""
    from inspect_cli import prior as prior_stage
    from inspect_cli.calibrate.api import run_all
    from inspect_cli.simulate.run import config_for, georef_for, simulate
    from inspect_cli.site import load_site
    from inspect_cli.survey.evaluate import evaluate
    from inspect_cli.survey.run import run as survey_run

    if not site_dir.is_dir():
        simulate(
            site_dir, config_for(args.scene, args.preset, args.seed), georef=georef_for("EPSG:3006", ORIGIN)
        )
    cal_path = w / "rig-calibrated.yaml"
    if not cal_path.is_file():
        run_all(site_dir, w / "rig-calibrating.yaml", w / "calibration-report", force=True)
        (w / "rig-calibrating.yaml").rename(cal_path)
    cal, true = load_rig(cal_path), load_rig(site_dir / "truth" / "rig.yaml")
    site = load_site(site_dir)
    prior = w / "prior-calibrated.tif"
    if not prior.is_file():
        prior_stage.run(site, cal, prior_stage.PriorConfig(), prior)
    rows = []
    for name, (rig, delta) in variants(cal, true).items():
        slug = "".join(c if c.isalnum() else "-" for c in name.lower())[:40]
        out = w / f"survey-{slug}"
        s = survey_run(site, rig, prior, out, force=True, refine_mount=False)  # the rig as calibrated
        e = evaluate(out, site_dir / "truth" / "asbuilt.tif")
        rows.append((name, delta, e, e["aligned"], s.summary.get("placement_sigma_cm")))
        print(args.seed, name, f"{e['median_abs_cm']:.2f} {e['std_cm']:.2f} {e['mean_cm']:+.2f}", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="tiny", choices=("tiny", "standard"))
    ap.add_argument("--scene", default="smooth-slope")
    ap.add_argument("--seeds", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--work", type=Path, default=ROOT.parent / "tmp-bench-gauge")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    head = header()
    lines = stamped("## Gauge study: what each gauge parameter carries (`bench_gauge.py`)", head)
    lines += [
        f"{args.scene}, {args.preset} preset, placed in EPSG:3006 by the simulator's GNSS (RTK noise and bias); the",
        "rig from `calibrate all` on the site's own captures, then one gauge parameter at a time replaced by its true",
        "value (the value column: true minus calibrated). As-is against truth/asbuilt.tif, cm; the change of the mean",
        "from the calibrated rig's; the aligned rotation about z, deg; the budget's total (survey.json",
        "`placement_sigma_cm`: every CAD link at its assumed sigma, whatever its value in this draw) beside the RMSE.",
        "",
    ]
    pooled: dict[str, list[tuple[float, float]]] = {}
    for seed in args.seeds:
        args.seed = seed
        w = args.work / f"{args.scene}-{args.preset}-{seed}"
        rows = study(w / "site", w, args)
        base = rows[0][2]
        lines += [
            f"### Seed {seed}",
            "",
            "| rig | value corrected | median abs | std | mean | RMSE | mean change | aligned z-rotation | budget total |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for name, delta, e, a, pb in rows:
            lines.append(
                f"| {name} | {delta} | {e['median_abs_cm']:.2f} | {e['std_cm']:.2f} | {e['mean_cm']:+.2f} | "
                f"{e['rmse_cm']:.2f} | {e['mean_cm'] - base['mean_cm']:+.2f} | {a['rotation_deg'][2]:+.3f} | "
                + ("-" if pb is None else f"{pb:.2f}")
                + " |"
            )
            if pb is not None and name in (rows[0][0], rows[-1][0]):
                pooled.setdefault(name, []).append((e["rmse_cm"], pb))
        lines.append("")
    lines += [
        "### Budget against the measured as-is error, pooled over the seeds",
        "",
        "The as-is RMSE also holds the survey's own error (a few mm with the true rig on the tiny preset), which the",
        "budget leaves out.",
        "",
        "| rig | runs | pooled as-is RMSE | pooled budget total | ratio |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, v in pooled.items():
        m = math.sqrt(np.mean([x[0] ** 2 for x in v]))
        b = math.sqrt(np.mean([x[1] ** 2 for x in v]))
        lines.append(f"| {name} | {len(v)} | {m:.2f} | {b:.2f} | {m / b:.2f} |")
    lines.append("")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print(args.out)


if __name__ == "__main__":
    main()
