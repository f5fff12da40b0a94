"""The gauge study (issue 19): what each gauge parameter of a calibrated rig carries of the as-is error.

`calibrate all` determines every sensor relative to every other; what it cannot observe is fixed by
convention (s2v's gauge, docs/calibration.md): the cabin frame's yaw (the boom axis's azimuth at its CAD
value) and the cabin LiDAR's x, y stay CAD; its roll, pitch and height come from the ground plane. The
survey adds the swing encoder's offset (CAD) and, placed by GNSS, the antenna mount (`calibrate placement`:
heading offset from the straight drive, height from the tape; lever x, y CAD, fitted by the survey's sweep).
This script surveys a georeferenced site (GNSS placement with the
simulator's RTK noise) with the calibrated rig, then with one gauge parameter at a time replaced by its
true value, and with all of them; each survey is evaluated as-is against truth/asbuilt.tif (median |error|,
std, mean, cm) and by its aligned rotation about z (deg). The cabin frame's correction
``D = T_cabin_lidar_cabin(true) T_cabin_lidar_cabin(cal)^-1`` is applied to the whole calibrated chain
(boom axis, ``T_boom_*``), split into its yaw, its x, y and the rest (roll, pitch, z). The antenna mount
is split into its heading offset, its lever arm's x, y and its height; since the drive finds the heading
offset in the calibrated chain, the cabin yaw and the heading offset are also made true together. Only values
change (covariances and sources stay the calibrated rig's). The boom IMU's offset is not
varied: s2v's mounts follow from it, so replacing it alone would only break the chain (docs/calibration.md).

Every variant is surveyed with ``refine_mount=False`` (``--no-refine-mount``): a survey in site coordinates
by default moves the camera's place by what the sweep's own poses see (docs/mount_check.md), which would
take up part of what the calibrated rig carries and hide it; one more row, the calibrated rig surveyed with
that default, shows what the sweep takes.

    .venv/bin/python tests/benchmarks/bench_gauge.py [--preset tiny] [--scenes smooth-slope] [--seeds 2 3]
        [--work DIR] [--placement-work DIR]

Sites and calibrated rigs: at the standard preset (the default) they are taken, read only, from
bench_placement.py's default ``--work`` (``PLACEMENT_WORK``; run it first, as run_all.py does), or from
``--placement-work DIR``; every site asked for must be there before anything is surveyed. At ``--preset
tiny`` (or ``--placement-work none``) each site is simulated and calibrated once under ``--work`` (a few
minutes at tiny). From bench_placement.py's ``--work DIR``: its sites
``DIR/<scene>-<preset>-seed<seed>/site`` and the calibration of their captures,
``DIR/calibrations-<preset>/<capture hash>/rig-calibrated.yaml``); a missing one is an error, never made
there. The priors and surveys go under ``--work`` and are run every time. Writes docs/benchmarks/gauge.md,
again after each site.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_placement import capture_hash, provision_site  # noqa: E402
from stamp import header, stamped  # noqa: E402

from inspect_cli.geometry import make_T, rot_z  # noqa: E402
from inspect_cli.rig import BoomJoint, Rig, load_rig  # noqa: E402

OUT = ROOT / "docs" / "benchmarks" / "gauge.md"
PLACEMENT_WORK = ROOT.parent / "tmp-bench-placement"
"""bench_placement.py's default --work: its cached standard sites and calibrated rigs."""
ORIGIN = (674_000.0, 6_580_000.0, 30.0, 37.0)
CALIBRATED = "calibrated (`calibrate all`)"
TRUE_RIG = "true rig (truth/rig.yaml)"
SWEEP = "calibrated, survey default (sweep refines the camera's place)"
"""The one row surveyed with the survey's default ``refine_mount`` instead of False."""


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
    """The cabin frame's correction ``D`` split into its yaw about the swing axis (the cabin origin), its x, y
    (``D``'s translation) and the rest (roll, pitch, z), each a 4x4: ``D = rest xy yaw``.

    The yaw is s2v's gauge parameter itself: the boom axis's azimuth, a turn of the whole calibrated chain about
    the swing axis, which the drive's heading offset (found in that chain) takes out. The x, y is then where that
    turn leaves the cabin LiDAR against its true place: not the LiDAR's own position error, which differs by the
    turn's arc at the LiDAR (about 1 cm for 0.4 deg at 1.5 m). Split about the LiDAR instead (its own yaw, then
    its own x, y), the as-is means add up as well, but the aligned z-rotations do not (measured on uneven-slope
    seed 0: the singles' sum 0.25 deg against 0.08 deg split about the swing axis), so the swing axis is kept."""
    D = true.T("T_cabin_lidar_cabin") @ np.linalg.inv(cal.T("T_cabin_lidar_cabin"))
    yaw = math.atan2(D[1, 0], D[0, 0])
    D_yaw = make_T(rot_z(yaw), np.zeros(3))
    D_xy = make_T(np.eye(3), np.r_[D[:2, 3], 0.0])
    D_rest = D @ np.linalg.inv(D_xy @ D_yaw)
    return {"all": D, "yaw": D_yaw, "xy": D_xy, "rest": D_rest}


def with_mount(rig: Rig, M: np.ndarray) -> Rig:
    """``rig`` with ``T_cabin_gnss``'s value ``M`` and the rig's own covariance and source kept: the survey's
    mount fit then starts from ``M`` with the calibrated rig's priors. (Source ``truth`` would hold the mount
    at 0 sigma, placement_mount.mount_priors, and so switch the fit off: another change than the value's.)"""
    return rig.with_transform(replace(rig.transforms["T_cabin_gnss"], matrix=M))


def antenna_parts(cal: Rig, true: Rig) -> dict[str, Rig]:
    """``cal`` with the antenna mount's heading offset (its rotation), its lever arm's x, y, or its height
    replaced by the true one, each alone (``with_mount``)."""
    Tg_t, Tg_c = true.T("T_cabin_gnss"), cal.T("T_cabin_gnss")

    def mount(rows: slice, cols: slice) -> Rig:
        M = Tg_c.copy()
        M[rows, cols] = Tg_t[rows, cols]
        return with_mount(cal, M)

    return {"heading": mount(slice(0, 3), slice(0, 3)), "xy": mount(slice(0, 2), 3), "z": mount(2, 3)}


def variants(cal: Rig, true: Rig) -> dict[str, tuple[Rig, str]]:
    """Name -> (rig, the true-minus-calibrated value it corrects), each surveyed with ``refine_mount=False``.

    Only values change: every covariance and source stays the calibrated rig's, so that the survey weighs each
    link as it does for the calibrated rig (the budget, the mount fit); the true rig is truth/rig.yaml whole."""
    parts = cabin_parts(cal, true)
    ant = antenna_parts(cal, true)
    rest_tilt = math.degrees(math.acos(max(-1.0, min(1.0, parts["rest"][2, 2]))))
    d_off = true.arm.swing_offset_deg - cal.arm.swing_offset_deg
    Tg_t, Tg_c = true.T("T_cabin_gnss"), cal.T("T_cabin_gnss")
    d_lever = (Tg_t[:3, 3] - Tg_c[:3, 3]) * 100
    d_hoff = math.degrees(math.atan2(Tg_t[1, 0], Tg_t[0, 0]) - math.atan2(Tg_c[1, 0], Tg_c[0, 0]))
    mount = with_mount(cal, Tg_t)
    everything = with_cabin_correction(mount, parts["all"])
    everything = replace(everything, arm=replace(everything.arm, swing_offset_deg=true.arm.swing_offset_deg))
    return {
        CALIBRATED: (cal, "-"),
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
        "antenna heading offset true": (ant["heading"], f"{d_hoff:+.3f} deg"),
        "antenna lever x, y true": (ant["xy"], f"{d_lever[0]:+.2f}, {d_lever[1]:+.2f} cm"),
        "antenna height true": (ant["z"], f"{d_lever[2]:+.2f} cm"),
        # The drive finds the heading offset in the calibrated camera chain, the cabin's yaw error included
        # (docs/calibration.md, placement calibration): the two are one link, made true together.
        "cabin frame yaw and antenna heading offset true": (
            with_cabin_correction(ant["heading"], parts["yaw"]),
            "-",
        ),
        "all of them true": (everything, "-"),
        TRUE_RIG: (true, "-"),
    }


@dataclass(frozen=True)
class Source:
    """Where one site and its calibrated rig come from."""

    site: Path
    """The site folder."""
    rig: Path
    """Its rig from `calibrate all`."""
    note: str
    """Where the site and the rig were made, for the document."""


def placement_cache(work: Path, scene: str, preset: str, seed: int, provision: bool = False) -> Source:
    """The site and calibrated rig bench_placement.py made under its ``--work`` ``work``; read, never written,
    unless ``provision``: then a missing one is made there by bench_placement's own ``provision_site`` (the
    site and the calibration bench_placement would make, about 12 min at the standard preset).

    Its layout (bench_placement.measure_site, provision_site): the site in
    ``work/<scene>-<preset>-seed<seed>/site``, its rig in ``work/calibrations-<preset>/<capture_hash>/``
    with made.json (which site it was calibrated on, the commit, seconds)."""
    site = work / f"{scene}-{preset}-seed{seed}" / "site"
    if provision:
        provision_site(site.parent, scene, preset, seed, work / f"calibrations-{preset}")
    again = f"bench_placement.py --preset {preset} --scenes {scene} --seeds {seed} --work {work}"
    if not (site / "site.yaml").is_file():
        raise SystemExit(f"error: {site}: no cached site ({again} makes it)")
    key = capture_hash(site)
    c = work / f"calibrations-{preset}" / key
    if not (c / "rig-calibrated.yaml").is_file():
        raise SystemExit(f"error: {c}: no cached calibration of {site}'s captures ({again} makes it)")
    made = json.loads((c / "made.json").read_text()) if (c / "made.json").is_file() else {}
    note = (
        f"{site}; rig {c / 'rig-calibrated.yaml'} (captures {key}, calibrated on {made.get('site', '?')} "
        f"at commit {made.get('commit', '?')})"
    )
    return Source(site, c / "rig-calibrated.yaml", note)


def own_site(w: Path, scene: str, preset: str, seed: int) -> Source:
    """The site and its calibration under ``w``, each made once (the default, without ``--placement-work``)."""
    from inspect_cli.calibrate.api import run_all
    from inspect_cli.simulate.run import config_for, georef_for, simulate

    site = w / "site"
    if not site.is_dir():
        simulate(site, config_for(scene, preset, seed), georef=georef_for("EPSG:3006", ORIGIN))
    cal = w / "rig-calibrated.yaml"
    if not cal.is_file():
        run_all(site, w / "rig-calibrating.yaml", w / "calibration-report", force=True)
        (w / "rig-calibrating.yaml").rename(cal)
    return Source(site, cal, f"{site}; rig {cal} (made here)")


def study(src: Source, w: Path, label: str) -> list[tuple]:
    """The prior of the calibrated rig and one survey per variant, under ``w``; one row per survey."""
    from inspect_cli import prior as prior_stage
    from inspect_cli.site import load_site
    from inspect_cli.survey.evaluate import evaluate
    from inspect_cli.survey.run import run as survey_run

    w.mkdir(parents=True, exist_ok=True)
    cal, true = load_rig(src.rig), load_rig(src.site / "truth" / "rig.yaml")
    site = load_site(src.site)
    prior = w / "prior-calibrated.tif"
    prior_stage.run(site, cal, prior_stage.PriorConfig(), prior)
    runs = [(n, rig, delta, False) for n, (rig, delta) in variants(cal, true).items()]
    runs.append((SWEEP, cal, None, None))
    rows = []
    for name, rig, delta, refine in runs:
        slug = "".join(c if c.isalnum() else "-" for c in name.lower())[:40]
        out = w / f"survey-{slug}"
        s = survey_run(site, rig, prior, out, force=True, refine_mount=refine)
        if delta is None:  # what the sweep moved the camera by, cabin frame
            a = (s.summary.get("mount_refine") or {}).get("applied") or {}
            delta = (
                f"camera moved {a['x_m'] * 100:+.2f}, {a['y_m'] * 100:+.2f} cm"
                if "x_m" in a
                else "not refined"
            )
        e = evaluate(out, src.site / "truth" / "asbuilt.tif")
        rows.append((name, delta, e, e["aligned"], s.summary.get("placement_sigma_cm")))
        print(
            f"{label}: {name}: {e['median_abs_cm']:.2f} / {e['std_cm']:.2f} / {e['mean_cm']:+.2f} cm, "
            f"z-rotation {e['aligned']['rotation_deg'][2]:+.3f} deg",
            file=sys.stderr,
            flush=True,
        )
    return rows


def site_table(rows: list[tuple]) -> list[str]:
    base, base_a = rows[0][2], rows[0][3]
    out = [
        "| rig | value corrected | median abs | std | mean | RMSE | mean change | aligned z-rotation "
        "| z-rotation change | budget total |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, delta, e, a, pb in rows:
        out.append(
            f"| {name} | {delta} | {e['median_abs_cm']:.2f} | {e['std_cm']:.2f} | {e['mean_cm']:+.2f} | "
            f"{e['rmse_cm']:.2f} | {e['mean_cm'] - base['mean_cm']:+.2f} | {a['rotation_deg'][2]:+.3f} | "
            f"{a['rotation_deg'][2] - base_a['rotation_deg'][2]:+.3f} | "
            + ("-" if pb is None else f"{pb:.2f}")
            + " |"
        )
    return out


def summary_table(done: dict[str, list[tuple]]) -> list[str]:
    """One row per variant, one column per site: the change of the mean (cm) and of the aligned z-rotation
    (deg) from the calibrated rig's; the first row is the calibrated rig's own median, mean and z-rotation."""
    names = list(done)
    out = [
        "| rig | " + " | ".join(names) + " |",
        "|---|" + "---:|" * len(names),
    ]
    first = next(iter(done.values()))

    def cal_cell(rows):
        e = rows[0][2]
        return f"{e['median_abs_cm']:.2f} / {e['mean_cm']:+.2f} / {rows[0][3]['rotation_deg'][2]:+.3f}"

    out.append(
        f"| {CALIBRATED}: median / mean / z-rotation | "
        + " | ".join(cal_cell(r) for r in done.values())
        + " |"
    )
    for i, row in enumerate(first[1:], start=1):
        cells = []
        for rows in done.values():
            e, a = rows[i][2], rows[i][3]
            dm = e["mean_cm"] - rows[0][2]["mean_cm"]
            dz = a["rotation_deg"][2] - rows[0][3]["rotation_deg"][2]
            cells.append(f"{dm:+.2f} / {dz:+.3f}")
        out.append(f"| {row[0]} | " + " | ".join(cells) + " |")
    return out


def document(head: str, args, asked: list[str], done: dict[str, list[tuple]], notes: dict[str, str]) -> str:
    # A study of one or two sites (the issue's own) is named by them: its part sits beside the full one.
    where = f": {', '.join(asked)}" if len(asked) <= 2 else ""
    lines = stamped(f"## Gauge study: what each gauge parameter carries (`bench_gauge.py`){where}", head)
    lines += [
        f"Measured by `.venv/bin/python tests/benchmarks/bench_gauge.py --preset {args.preset} --scenes "
        f"{' '.join(args.scenes)} --seeds {' '.join(map(str, args.seeds))}"
        + (f" --placement-work {args.placement_work}" if args.placement_work else "")
        + "`.",
        "",
        f"{', '.join(args.scenes)}, {args.preset} preset, placed in EPSG:3006 by the simulator's GNSS (RTK noise and",
        "bias); the rig from `calibrate all` on the site's own captures, then one gauge parameter at a time replaced by",
        "its true value (the value column: true minus calibrated; only values change, every covariance and source",
        "stays the calibrated rig's, so the survey's mount fit and the budget weigh each link as for the calibrated",
        "rig; the drive's heading offset is also made true together with the cabin frame's yaw, which the drive found",
        "it in). As-is against truth/asbuilt.tif, cm; the change of the mean from the calibrated rig's; the aligned",
        "rotation about z, deg, and its change; the budget's total (survey.json `placement_sigma_cm`: every CAD link",
        "at its assumed sigma, whatever its value in this draw) beside the RMSE. Every row is surveyed with `--no-refine-mount` (the rig as calibrated), but the last: the",
        "calibrated rig with the survey's default, where the sweep's poses move the camera's place (value column:",
        "by how much, cabin frame).",
        "",
        f"Sites done ({len(done)} of {len(asked)}): {', '.join(done) or 'none'}.",
        "",
    ]
    if done:
        lines += [
            "### What each parameter carries, per site",
            "",
            "Change of the as-is mean (cm) / of the aligned z-rotation (deg) when that parameter alone is made true;",
            "the first row is the calibrated rig's own as-is median |e| / mean (cm) / aligned z-rotation (deg).",
            "",
            *summary_table(done),
            "",
        ]
    pooled: dict[str, list[tuple[float, float]]] = {}
    for label, rows in done.items():
        lines += [f"### {label}", "", f"Site and rig: {notes[label]}.", "", *site_table(rows), ""]
        for name, _, e, _, pb in rows:
            if pb is not None and name in (CALIBRATED, TRUE_RIG, SWEEP):
                pooled.setdefault(name, []).append((e["rmse_cm"], pb))
    if pooled:
        lines += [
            "### Budget against the measured as-is error, pooled over the sites",
            "",
            "The as-is RMSE also holds the survey's own error (a few mm with the true rig), which the budget leaves out.",
            "",
            "| rig | runs | pooled as-is RMSE | pooled budget total | ratio |",
            "|---|---:|---:|---:|---:|",
        ]
        for name, v in pooled.items():
            m = math.sqrt(np.mean([x[0] ** 2 for x in v]))
            b = math.sqrt(np.mean([x[1] ** 2 for x in v]))
            lines.append(f"| {name} | {len(v)} | {m:.2f} | {b:.2f} | {m / b:.2f} |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    # By default the standard study on bench_placement's cache (make benchmark runs bench_placement first);
    # --preset tiny simulates and calibrates its own small sites (seeds 2 and 3 unless given).
    ap.add_argument("--preset", default="standard", choices=("tiny", "standard"))
    ap.add_argument("--scenes", "--scene", nargs="+", default=None, dest="scenes")
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--work", type=Path, default=ROOT.parent / "tmp-bench-gauge", help="Priors, surveys (and, "
                    "without --placement-work, the sites and calibrations) go here.")  # fmt: skip
    ap.add_argument("--placement-work", type=Path, default=None, help="Take the sites and calibrated rigs, read "
                    "only, from bench_placement.py's --work DIR (standard default: its default --work; "
                    "'none': simulate and calibrate here).")  # fmt: skip
    ap.add_argument("--provision", action="store_true", help="Make a site and calibration missing from the "
                    "--placement-work cache there, as bench_placement.py would (the issue's own site, seed 91731, "
                    "is not in its default run).")  # fmt: skip
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    standard = args.preset == "standard"
    args.scenes = args.scenes or (
        ["uneven-slope", "smooth-slope", "crater-slope", "flat"] if standard else ["smooth-slope"]
    )
    args.seeds = args.seeds or ([0, 1] if standard else [2, 3])
    if args.placement_work is None and standard:
        args.placement_work = PLACEMENT_WORK
    elif args.placement_work is not None and str(args.placement_work) == "none":
        args.placement_work = None
    logging.basicConfig(level=logging.ERROR)
    head = header()
    asked = [f"{scene} seed {seed}" for scene in args.scenes for seed in args.seeds]
    done: dict[str, list[tuple]] = {}
    notes: dict[str, str] = {}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    # Every cached site first: a cache short of one must not leave gauge.md rewritten with part of the study.
    cached = (
        {
            (sc, sd): placement_cache(args.placement_work, sc, args.preset, sd, args.provision)
            for sc in args.scenes
            for sd in args.seeds
        }
        if args.placement_work is not None
        else {}
    )
    for scene in args.scenes:  # a run cut short has every seed of the first scenes
        for seed in args.seeds:
            label = f"{scene} seed {seed}"
            w = args.work / f"{scene}-{args.preset}-{seed}"
            src = cached[(scene, seed)] if cached else own_site(w, scene, args.preset, seed)
            notes[label] = src.note
            done[label] = study(src, w, label)
            args.out.write_text(document(head, args, asked, done, notes))
    print(args.out)


if __name__ == "__main__":
    main()
