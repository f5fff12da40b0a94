"""Benchmark of `inspect survey` against the simulator's truth; writes docs/benchmarks/survey.md.

For each of the paper's four Table II scenes at the ``standard`` preset (140 stereo frames at 1280x720,
swing -30..30 degrees, joint readings with the paper's sensor errors), with the true rig standing in for
a calibrated one:

- LiDAR only: ``inspect prior`` (inspect_cli/prior.py) on the site's scans;
- single-view stereo: ``inspect survey --method single-view`` (one rectified pair, SGBM);
- multi-view: ``inspect survey`` (affine KLT seeded by that prior, two-step BA, dense step);

each evaluated with ``inspect evaluate`` against truth/asbuilt.tif, as-is and after the best-fit rigid
alignment. Table I: the same survey with ``--ba full`` on the scenes given by ``--full`` (seconds per m2).
Every survey runs in its own process under ``/usr/bin/time`` so its wall time and peak memory are its own.

    .venv/bin/python tests/benchmarks/bench_survey.py                     # all four scenes and the robustness site
    .venv/bin/python tests/benchmarks/bench_survey.py --scenes smooth-slope --full smooth-slope --no-robust

Sites: ``inspect simulate --scene S --preset P --seed 0`` (and the robustness site, the same with 10 % of the
frames blurred and 5 % dust), made once under the sites root by sites.py and reused. Scenes not run this time
keep their results from docs/benchmarks/survey.json, and the section names the run each came from.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from host_index import cpu_times, host_index_s, steal_fraction
from sites import INSPECT, SiteSpec, add_sites_argument, provision_all, sites_root
from stamp import commit, header, now, stamped

ROOT = Path(__file__).resolve().parents[2]
SCENES = ("smooth-slope", "crater-slope", "uneven-slope", "flat")
PAPER_II = {  # Table II of the paper, cm: (median, std) per row and scene
    "LiDAR only": {
        "smooth-slope": (2.7, 6.0),
        "crater-slope": (1.4, 5.9),
        "uneven-slope": (0.8, 8.8),
        "flat": (3.0, 4.2),
    },
    "Single-view stereo": {
        "smooth-slope": (1.5, 13.4),
        "crater-slope": (1.5, 4.2),
        "uneven-slope": (2.8, 3.7),
        "flat": (9.1, 4.0),
    },
    "Multi-view stereo": {
        "smooth-slope": (0.4, 4.7),
        "crater-slope": (0.6, 2.8),
        "uneven-slope": (0.8, 7.0),
        "flat": (0.5, 2.7),
    },
}


def survey_cmd(site: Path, rig: Path, prior: Path, out: Path, *extra: str) -> list[str]:
    """The ``inspect survey ... --json`` command line every benchmark runs."""
    return [INSPECT, "-q", "survey", str(site), "--rig", str(rig), "--prior", str(prior), "-o", str(out)] + [
        "--force",
        "--json",
        *extra,
    ]


def timed(cmd: list[str]) -> tuple[dict, float, float]:
    """Run a command printing JSON; return (json, wall s, peak RSS GB)."""
    t0 = time.perf_counter()
    c0 = cpu_times()
    r = subprocess.run(["/usr/bin/time", "-f", "MAXRSS_KB %M", *cmd], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    steal = steal_fraction(c0, cpu_times())
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    rss = [ln for ln in r.stderr.splitlines() if ln.startswith("MAXRSS_KB")]
    gb = int(rss[-1].split()[1]) / 1e6 if rss else float("nan")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    if isinstance(out, dict) and steal is not None:
        out["host_steal"] = steal  # the hypervisor's share of the CPU during the command
    return out, wall, gb


def evaluate(out: Path, site: Path) -> dict:
    """``inspect evaluate OUT --reference SITE/truth/asbuilt.tif --json``: as-is and aligned error."""
    r = subprocess.run(
        [INSPECT, "-q", "evaluate", str(out), "--reference", str(site / "truth" / "asbuilt.tif"), "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(r.stdout)


def footprint_m2(site: Path) -> float:
    """Area of the ROI's truth cells that the left camera sees in at least one frame (true poses).

    The ground the sweep can reconstruct at all: the denominator of a survey's coverage of what it saw.
    """
    import csv

    import numpy as np
    import yaml
    from scipy.spatial.transform import Rotation

    sys.path.insert(0, str(ROOT))
    from inspect_cli.geometry import invert
    from inspect_cli.io.dem import read_dem
    from inspect_cli.rig import load_rig

    t = read_dem(site / "truth" / "asbuilt.tif")
    X, Y = t.grid.centers()
    z = t.elevation
    roi = yaml.safe_load((site / "site.yaml").read_text())["roi_vehicle_m"]
    m = np.isfinite(z) & (X >= roi["xmin"]) & (X <= roi["xmax"]) & (Y >= roi["ymin"]) & (Y <= roi["ymax"])
    P = np.c_[X[m], Y[m], z[m]]
    cam = load_rig(site / "truth" / "rig.yaml").camera("left")
    seen = np.zeros(len(P), bool)
    for row in csv.DictReader((site / "truth" / "poses.csv").open()):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat([float(row[f"left_q{c}"]) for c in "xyzw"]).as_matrix()
        T[:3, 3] = [float(row[f"left_t{c}_m"]) for c in "xyz"]
        Ti = invert(T)
        uv, front = cam.project(P @ Ti[:3, :3].T + Ti[:3, 3])
        seen |= front & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    return float(seen.sum() * t.grid.cell_m**2)


def placement(site: Path, out: Path) -> dict:
    """The sweep's yaw error (mean camera-centre azimuth of poses.csv against truth/poses.csv), and the
    best the joint readings allow: the same priors' placement of the *true* relative poses."""
    import numpy as np

    sys.path.insert(0, str(ROOT))
    from scipy.spatial.transform import Rotation

    from inspect_cli.geometry import make_T
    from inspect_cli.io.tables import read_table
    from inspect_cli.rig import load_rig
    from inspect_cli.site import load_site
    from inspect_cli.survey import ba
    from inspect_cli.survey.poses import kinematic_poses
    from inspect_cli.survey.sweep import load_sweep

    def poses(path: Path, pre: str) -> np.ndarray:
        t = read_table(path, ("frame",))
        q = np.stack([t[f"{pre}q{c}"] for c in "xyzw"], axis=1)
        return make_T(Rotation.from_quat(q).as_matrix(), np.stack([t[f"{pre}t{c}_m"] for c in "xyz"], axis=1))

    def yaw_deg(T: np.ndarray, T_true: np.ndarray) -> float:
        a = np.arctan2(T[:, 1, 3], T[:, 0, 3]) - np.arctan2(T_true[:, 1, 3], T_true[:, 0, 3])
        return float(np.degrees(np.angle(np.mean(np.exp(1j * a)))))

    T_true = poses(site / "truth" / "poses.csv", "left_")
    rig = load_rig(site / "truth" / "rig.yaml")
    sweep = load_sweep(load_site(site), rig)
    T0 = kinematic_poses(rig, sweep.readings_deg)
    T_best, _ = ba.settle_gauge(
        T_true, np.zeros((1, 3)), T0, ba.pose_prior_covariance(rig, sweep.readings_deg)
    )
    return {
        "yaw_deg": yaw_deg(poses(out / "poses.csv", ""), T_true),
        "best_yaw_deg": yaw_deg(T_best, T_true),
        "readings_only_yaw_deg": yaw_deg(T0, T_true),
    }


def site_facts(site: Path) -> dict:
    """What the section's prose quotes of a site: site.yaml's ``simulated`` block and the left camera's
    median height above the vehicle's ground level (truth/poses.csv)."""
    import csv
    import statistics

    import yaml

    heights = [float(r["left_tz_m"]) for r in csv.DictReader((site / "truth" / "poses.csv").open())]
    return {
        "simulated": yaml.safe_load((site / "site.yaml").read_text())["simulated"],
        "camera_height_m": statistics.median(heights),
    }


def bench_scene(site: Path, work: Path, full: bool) -> dict:
    rig = site / "truth" / "rig.yaml"
    prior = work / "prior.tif"
    res: dict = {
        "site": str(site),
        "run": {"commit": commit(), "date": now()},
        **site_facts(site),
        "footprint_m2": footprint_m2(site),
    }
    pj, pw, pm = timed([INSPECT, "-q", "prior", str(site), "--rig", str(rig), "-o", str(prior), "--json"])
    res["lidar"] = {"eval": evaluate(prior, site), "wall_s": pw, "peak_gb": pm}
    for key, extra in (("single", ["--method", "single-view"]), ("multi", []), ("full", ["--ba", "full"])):
        if key == "full" and not full:
            continue
        if key == "multi":
            res["host_index_s"] = host_index_s()
        out = work / f"out-{key}"
        s, w, m = timed(survey_cmd(site, rig, prior, out, *extra))
        res[key] = {"survey": s, "eval": evaluate(out, site), "wall_s": w, "peak_gb": m}
        if key != "single":
            res[key]["placement"] = placement(site, out)
            rows = (out / "poses.csv").read_text().splitlines()[1:]
            res[key]["used_frames"] = [int(x.split(",")[0]) for x in rows if x.endswith(",refined")]
        print(
            f"{site.name} {key}: {json.dumps({k: res[key]['eval'][k] for k in ('median_abs_cm', 'std_cm')})} aligned "
            f"{json.dumps({k: res[key]['eval']['aligned'][k] for k in ('median_abs_cm', 'std_cm')})} {w:.0f} s",
            file=sys.stderr,
        )
    return res


ROBUST = "robust:smooth-slope"
"""Key of the robustness run: smooth-slope with 10 % of its frames motion-blurred and 5 % LiDAR dust."""
ROBUST_OPTIONS = (("--blur-fraction", "0.1"), ("--dust-fraction", "0.05"))


def scene_spec(scene: str, preset: str = "standard") -> SiteSpec:
    """The site every survey benchmark measures ``scene`` on (seed 0, the simulator's defaults)."""
    return SiteSpec(scene, preset, 0)


def robust_spec(preset: str = "standard") -> SiteSpec:
    return SiteSpec("smooth-slope", preset, 0, ROBUST_OPTIONS)


def bench_robust(site: Path, work: Path) -> dict:
    """Prior and multi-view survey on the robustness site; which frames were truly blurred and which dropped."""
    res = bench_scene(site, work, False)
    res.pop("single", None)
    lines = (site / "truth" / "blurred_frames.csv").read_text().split()
    res["blurred_true"] = sorted(int(v) for v in lines[1:])
    res["frame_step_deg"] = json.loads((work / "out-multi" / "survey.json").read_text())["config"][
        "frame_step_deg"
    ]
    return res


def _robust_md(results: dict) -> list[str]:
    r = results.get(ROBUST)
    if r is None:
        return []
    clean = results.get("smooth-slope")
    true_b = set(r["blurred_true"])
    found = set(r["multi"]["survey"]["blurred_frames"])
    used = set(r["multi"].get("used_frames", []))  # (absent in results from before frame selection)
    examined = r["multi"]["survey"].get("frames_examined")
    sim = r["simulated"]
    clean_txt = ""
    if clean is not None:
        cs = clean["simulated"]
        clean_txt = (
            f" (the clean site has {100 * cs['blur_fraction']:.0f} % blur and {100 * cs['dust_fraction']:.0f} % dust; "
            f"it has {cs['swing_sigma_deg']:g} degree swing-encoder error per reading)"
        )
    L = [
        f"### Robustness: {100 * sim['blur_fraction']:.0f} % of frames motion-blurred, {100 * sim['dust_fraction']:.0f} % "
        f"LiDAR dust, {sim['swing_sigma_deg']:g} degree swing encoder",
        "",
        f"Site `{Path(r['site']).name}`: `inspect simulate --scene {sim['scene']} --preset {sim['preset']} --seed {sim['seed']} "
        f"--blur-fraction {sim['blur_fraction']:g} --dust-fraction {sim['dust_fraction']:g}`{clean_txt}. "
        "Median absolute error / standard deviation, cm:",
        "",
        "| run | LiDAR prior | multi-view as-is | multi-view aligned | area m2 | wall s |",
        "|---|---|---|---|---|---|",
    ]
    for name, x in (("robustness site", r), ("clean site", clean)):
        if x is None:
            continue
        lv, mv = x["lidar"]["eval"], x["multi"]["eval"]
        L.append(
            f"| {name} | {lv['median_abs_cm']:.2f} / {lv['std_cm']:.2f} | {mv['median_abs_cm']:.2f} / {mv['std_cm']:.2f} "
            f"| {mv['aligned']['median_abs_cm']:.2f} / {mv['aligned']['std_cm']:.2f} | {x['multi']['survey']['area_m2']:.1f} "
            f"| {x['multi']['wall_s']:.1f} |"
        )
    step = r.get("frame_step_deg", "?")
    L += [
        "",
        f"Blurred frames: {len(true_b)} simulated. The survey decoded and scored {examined} of the "
        f"{r['multi']['survey']['frames']} frames (a frame every {step} deg, the end guards, and neighbours "
        f"of blurred ones), found "
        f"{len(found)} blurred, {len(true_b & found)} of them truly blurred (sharp frames reported blurred: "
        f"{sorted(found - true_b)}), and used {len(used)} frames, of which blurred: {sorted(used & true_b)}.",
        "",
    ]
    return L


def _f1(v) -> str:
    return "-" if v is None else f"{v:.1f}"


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f}"


def _f3(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def _f2(v) -> str:
    return "-" if v is None else f"{v:.2f}"


def _cell(e: dict | None, key: str) -> str:
    if e is None or e.get(key) is None:
        return "-"
    return f"{e[key]:.2f}"


def _span(vals, fmt: str) -> str:
    lo, hi = format(min(vals), fmt), format(max(vals), fmt)
    return lo if lo == hi else f"{lo}-{hi}"


def _earlier_runs(results: dict, run: dict | None) -> list[str]:
    """A line naming the results that come from another run than this one (kept from survey.json)."""
    other = {k: v["run"] for k, v in results.items() if v.get("run") != run}
    if not other:
        return []
    txt = "; ".join(f"{k}: commit {r['commit']}, {r['date']}" for k, r in other.items())
    return [f"Results of another run than the stamp's (kept from docs/benchmarks/survey.json): {txt}.", ""]


def write_md(results: dict, path: Path, head: str, run: dict | None = None) -> None:
    """The section from ``results`` (scene -> bench_scene's dict); ``run``: this run's commit and date."""
    scenes = [s for s in SCENES if s in results]
    sim = results[scenes[0]]["simulated"]
    w, h = round(1280 * sim["image_scale"]), round(720 * sim["image_scale"])
    L = stamped("## Survey (`inspect survey`, `inspect evaluate`)", head)
    L += _earlier_runs(results, run)
    L += [
        f"Preset `{sim['preset']}` ({sim['frames']} stereo frames, {w}x{h}, swing {sim['swing_range_deg'][0]:g}.."
        f"{sim['swing_range_deg'][1]:g} deg, swing encoder {sim['swing_sigma_deg']:g} deg per reading), true rig as the",
        "calibrated one, elevation error against truth/asbuilt.tif on the survey DEM's valid 5 cm cells, in cm.",
        "Reproduce: `.venv/bin/python tests/benchmarks/bench_survey.py"
        + ("" if sim["preset"] == "standard" else f" --preset {sim['preset']}")
        + "`. Each survey ran as its own process; wall times",
        "on this machine vary between runs (docs/survey.md gives repeats and load; the survey_repeat section measures them).",
        "",
        "### Table II layout: median absolute error / standard deviation (cm)",
        "",
        "| Method | " + " | ".join(f"{s} median | {s} std" for s in scenes) + " |",
        "|---|" + "---|---|" * len(scenes),
    ]
    rows = (("LiDAR only", "lidar"), ("Single-view stereo", "single"), ("Multi-view stereo (ours)", "multi"))
    for label, key in rows:
        for mode in ("as-is", "aligned"):
            cells = []
            for s in scenes:
                r = results[s].get(key)
                e = None if r is None else (r["eval"] if mode == "as-is" else r["eval"]["aligned"])
                cells += [_cell(e, "median_abs_cm"), _cell(e, "std_cm")]
            L.append(f"| {label}, {mode} | " + " | ".join(cells) + " |")
    for label, d in PAPER_II.items():
        L.append(f"| paper: {label} | " + " | ".join(f"{d[s][0]} | {d[s][1]}" for s in scenes) + " |")
    L += ["", "Coverage (fraction of the ROI's reference cells with a survey elevation) and area:", ""]
    L += [
        "| Scene | LiDAR coverage | camera footprint in ROI m2 | single-view area m2 | multi-view area m2 | "
        "multi-view coverage of ROI | of footprint | multi-view points |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in scenes:
        r = results[s]
        fp = r.get("footprint_m2")
        a = r["multi"]["survey"]["area_m2"]
        L.append(
            f"| {s} | {r['lidar']['eval']['coverage']:.2f} | {_f1(fp)} | {r['single']['survey']['area_m2']:.1f} | {a:.1f} | "
            f"{r['multi']['eval']['coverage']:.2f} | {_f2(a / fp if fp else None)} | {r['multi']['survey']['points']} |"
        )
    fps = [results[s]["footprint_m2"] for s in scenes if results[s].get("footprint_m2")]
    fp_each = ", ".join(
        f"{sc} {results[sc]['footprint_m2']:.1f}" for sc in scenes if results[sc].get("footprint_m2")
    )
    cam_h = [results[s]["camera_height_m"] for s in scenes]
    L += [
        "",
        "Camera footprint: the ROI's cells the left camera sees in at least one frame (true poses). The paper's",
        "140 frames over -30..30 degrees covered 75-101 m2 (Table I); this preset's left camera, at a median "
        f"{_span(cam_h, '.1f')} m",
        f"above the vehicle's ground level with the boom at {sim['boom_deg']:g} degrees, sees {_span(fps, '.1f')} m2 of the ROI "
        f"({fp_each}), so its s/m2 is measured over that area.",
    ]
    L += [
        "",
        "Placement: the sweep's yaw error about the swing axis (mean camera-centre azimuth of poses.csv",
        "against truth/poses.csv), the best the joint readings allow (the same pose priors' placement of the",
        "true relative poses), and the readings' frame-by-frame mean:",
        "",
        "| Scene | survey yaw deg | best from the readings deg | readings' mean deg |",
        "|---|---|---|---|",
    ]
    for s in scenes:
        pl = results[s]["multi"].get("placement")
        if pl:
            L.append(
                f"| {s} | {pl['yaw_deg']:.3f} | {pl['best_yaw_deg']:.3f} | {pl['readings_only_yaw_deg']:.3f} |"
            )
    overhead = [
        results[sc][k]["wall_s"] - results[sc][k]["survey"]["seconds"]
        for sc in scenes
        for k in ("multi", "full", "single")
        if results[sc].get(k)
    ]
    L += ["", "### Table I layout: computation time", ""]
    L += [
        "| Scene | Method | Area m2 | Wall s | s/m2 (wall) | whole command s | its s/m2 | CPU s | CPU s/m2 | BA s | peak memory GB | aligned median cm | host index s | steal % |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in scenes:
        for key, label in (("multi", "two-step BA"), ("full", "full BA"), ("single", "single-view")):
            r = results[s].get(key)
            if r is None:
                continue
            sv = r["survey"]
            cpu = sv.get("cpu_s")
            cpu_txt = f"{cpu:.1f} | {cpu / sv['area_m2']:.3f}" if cpu else "- | -"
            L.append(
                f"| {s} | {label} | {sv['area_m2']:.1f} | {sv['seconds']:.1f} | {sv['s_per_m2']:.3f} | "
                f"{r['wall_s']:.1f} | {r['wall_s'] / sv['area_m2']:.3f} | {cpu_txt} | "
                f"{sv['timings_s'].get('bundle_adjustment', 0):.1f} | {r['peak_gb']:.2f} | {r['eval']['aligned']['median_abs_cm']:.3f} | "
                f"{_f3(results[s].get('host_index_s')) if key == 'multi' else ''} | {_pct(sv.get('host_steal'))} |"
            )
    L += [
        "",
        "Wall s: survey.json's `seconds` (the call of the survey to its return: inputs read, outputs written); the",
        "whole command (`inspect survey ...` under /usr/bin/time) adds Python's start-up, imports and exit "
        f"({_span(overhead, '.1f')} s here).",
        "Peak memory: the largest process's RSS",
        "(the forked tracking worker shares the parent's pages). Host index: seconds of a fixed single-threaded",
        "workload (tests/benchmarks/host_index.py, two processes at once) just before the multi-view survey; steal %:",
        "the share of the CPU the hypervisor gave to other guests during the command (/proc/stat). Both move within",
        "a session on this VM, and survey times move with them (docs/survey.md, Measured).",
    ]
    L += ["", "Stage timings of the multi-view surveys (s):", ""]
    stages = ["poses", "decode", "tracking", "bundle_adjustment", "dense", "dem", "write"]
    L += ["| Scene | " + " | ".join(stages) + " |", "|---|" + "---|" * len(stages)]
    for s in scenes:
        t = results[s]["multi"]["survey"]["timings_s"]
        L.append(f"| {s} | " + " | ".join(f"{t.get(k, 0):.1f}" for k in stages) + " |")
    L += [
        "",
        "Paper, Table I: two-step BA 0.64 s/m2 (upward slope, 75 m2) and 0.584 s/m2 (flat, 101 m2) on four cores; full",
        "BA 11.1 and 9.68 s/m2. COLMAP (pycolmap) on the same kind of sweep, whole and in part: the section",
        '"Against COLMAP" (tests/benchmarks/bench_colmap.py), measured on this machine.',
        "",
    ]
    L += _robust_md(results)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(L) + "\n")


def load_results(path: Path, preset: str) -> tuple[dict, str | None]:
    """Results of earlier runs kept in ``path`` (survey.json) for ``preset``, and the stamp they were written under.

    Results that do not record their run (written before this script did) are dropped: a table row must
    name the commit it was measured at.
    """
    if not path.is_file():
        return {}, None
    data = json.loads(path.read_text())
    keep = {
        k: v
        for k, v in data.items()
        if (k in SCENES or k == ROBUST)
        and isinstance(v, dict)
        and v.get("run")
        and v.get("simulated", {}).get("preset") == preset
    }
    return keep, data.get("stamp")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="*", default=list(SCENES), choices=SCENES)
    ap.add_argument(
        "--full", nargs="*", default=["smooth-slope", "flat"], help="Scenes that also run --ba full."
    )
    ap.add_argument("--preset", default="standard", choices=["tiny", "standard"], help="Preset of the sites.")
    ap.add_argument("--work", type=Path, default=None, help="Survey outputs (default SITES/bench-survey).")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks" / "survey.md")
    ap.add_argument(
        "--render", action="store_true", help="Only rewrite the section from survey.json beside --out."
    )
    ap.add_argument(
        "--robust",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="Also run the robustness site (10 %% blur, 5 %% dust).",
    )
    add_sites_argument(ap)
    a = ap.parse_args()
    root = sites_root(a.sites)
    work_root = a.work or root / "bench-survey"
    specs = {scene: scene_spec(scene, a.preset) for scene in a.scenes}
    if a.robust:
        specs[ROBUST] = robust_spec(a.preset)
    store = a.out.parent / "survey.json"
    results, old_stamp = load_results(store, a.preset)
    if a.dry_run:
        provision_all(specs.values(), root, dry_run=True)
        print(f"write {a.out} and {store}; survey outputs under {work_root}")
        return 0
    if a.render:
        if not results or old_stamp is None:
            print(f"error: {store} holds no results of this script for preset {a.preset}", file=sys.stderr)
            return 1
        write_md(results, a.out, old_stamp, next(iter(results.values()))["run"])
        return 0
    head = header()
    run = {"commit": commit(), "date": now()}
    sites = provision_all(specs.values(), root)

    def save() -> None:
        write_md(results, a.out, head, run)
        store.write_text(json.dumps({"stamp": head, **results}, indent=1) + "\n")

    for key, spec in specs.items():
        work = work_root / ("robust" if key == ROBUST else key)
        work.mkdir(parents=True, exist_ok=True)
        if key == ROBUST:
            results[key] = bench_robust(sites[spec], work)
        else:
            results[key] = bench_scene(sites[spec], work, key in a.full)
        results[key]["run"] = run
        save()
    print(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
