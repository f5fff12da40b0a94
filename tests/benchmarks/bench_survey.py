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

    .venv/bin/python tests/benchmarks/bench_survey.py                     # all four scenes
    .venv/bin/python tests/benchmarks/bench_survey.py --scenes smooth-slope --full smooth-slope

Sites are reused from /work/tmp-sites (or --sites DIR) and simulated there when missing (minutes each).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from host_index import cpu_times, host_index_s, steal_fraction

ROOT = Path(__file__).resolve().parents[2]
INSPECT = str(ROOT / ".venv" / "bin" / "inspect")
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


def _site(sites: Path, scene: str) -> Path:
    for name in (f"{scene}-standard", f"{scene}-standard-seed0"):
        p = sites / name
        if (p / "truth" / "asbuilt.tif").is_file() and (p / "survey" / "frames.csv").is_file():
            return p
    return simulate_standard(sites / f"{scene}-standard-seed0", scene)


def simulate_standard(p: Path, scene: str, *extra: str) -> Path:
    """``inspect simulate`` a standard-preset site of ``scene`` (seed 0) into ``p``, with ``extra`` options."""
    print(f"simulating {p} ...", file=sys.stderr)
    subprocess.run(
        [INSPECT, "-q", "simulate", str(p), "--scene", scene, "--preset", "standard", "--seed", "0", *extra]
        + ["--force"],
        check=True,
    )
    return p


def survey_cmd(site: Path, rig: Path, prior: Path, out: Path, *extra: str) -> list[str]:
    """The ``inspect survey ... --json`` command line every benchmark runs."""
    return [INSPECT, "-q", "survey", str(site), "--rig", str(rig), "--prior", str(prior), "-o", str(out)] + [
        "--force",
        "--json",
        *extra,
    ]


def _timed(cmd: list[str]) -> tuple[dict, float, float]:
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


def _evaluate(out: Path, site: Path) -> dict:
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
    from inspect_cli.survey import run as sr

    def poses(path: Path, pre: str) -> np.ndarray:
        t = read_table(path, ("frame",))
        q = np.stack([t[f"{pre}q{c}"] for c in "xyzw"], axis=1)
        return make_T(Rotation.from_quat(q).as_matrix(), np.stack([t[f"{pre}t{c}_m"] for c in "xyz"], axis=1))

    def yaw_deg(T: np.ndarray, T_true: np.ndarray) -> float:
        a = np.arctan2(T[:, 1, 3], T[:, 0, 3]) - np.arctan2(T_true[:, 1, 3], T_true[:, 0, 3])
        return float(np.degrees(np.angle(np.mean(np.exp(1j * a)))))

    T_true = poses(site / "truth" / "poses.csv", "left_")
    rig = load_rig(site / "truth" / "rig.yaml")
    sweep = sr.load_sweep(load_site(site), rig)
    T0 = sr.kinematic_poses(rig, sweep.readings_deg)
    T_best, _ = ba.settle_gauge(
        T_true, np.zeros((1, 3)), T0, ba.pose_prior_covariance(rig, sweep.readings_deg)
    )
    return {
        "yaw_deg": yaw_deg(poses(out / "poses.csv", ""), T_true),
        "best_yaw_deg": yaw_deg(T_best, T_true),
        "readings_only_yaw_deg": yaw_deg(T0, T_true),
    }


def bench_scene(site: Path, work: Path, full: bool) -> dict:
    rig = site / "truth" / "rig.yaml"
    prior = work / "prior.tif"
    res: dict = {"site": str(site), "footprint_m2": footprint_m2(site)}
    pj, pw, pm = _timed([INSPECT, "-q", "prior", str(site), "--rig", str(rig), "-o", str(prior), "--json"])
    res["lidar"] = {"eval": _evaluate(prior, site), "wall_s": pw, "peak_gb": pm}
    for key, extra in (("single", ["--method", "single-view"]), ("multi", []), ("full", ["--ba", "full"])):
        if key == "full" and not full:
            continue
        if key == "multi":
            res["host_index_s"] = host_index_s()
        out = work / f"out-{key}"
        s, w, m = _timed(survey_cmd(site, rig, prior, out, *extra))
        res[key] = {"survey": s, "eval": _evaluate(out, site), "wall_s": w, "peak_gb": m}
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


def robust_site(sites: Path) -> Path:
    p = sites / "smooth-slope-robust"
    if not (p / "truth" / "blurred_frames.csv").is_file():
        simulate_standard(p, "smooth-slope", "--blur-fraction", "0.1", "--dust-fraction", "0.05")
    return p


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
    L = [
        "### Robustness: 10 % of frames motion-blurred, 5 % LiDAR dust, 2 degree swing encoder",
        "",
        "Site `smooth-slope-robust`: `inspect simulate --scene smooth-slope --preset standard --seed 0",
        "--blur-fraction 0.1 --dust-fraction 0.05` (the clean site has 0 % blur and 1 % dust; both have the",
        "2 degree swing-encoder error per reading). Median absolute error / standard deviation, cm:",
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


def write_md(results: dict, path: Path) -> None:
    scenes = [s for s in SCENES if s in results]
    L = ["## Survey (`inspect survey`, `inspect evaluate`)", ""]
    L += [
        "Standard preset (140 stereo frames, 1280x720, swing -30..30 deg, swing encoder 2 deg per reading), true rig as the",
        "calibrated one, elevation error against truth/asbuilt.tif on the survey DEM's valid 5 cm cells, in cm.",
        "Reproduce: `.venv/bin/python tests/benchmarks/bench_survey.py`. Each survey ran as its own process on a",
        "2-core machine; wall times on this machine vary between runs (docs/survey.md gives repeats and load).",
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
    L += [
        "",
        "Camera footprint: the ROI's cells the left camera sees in at least one frame (true poses). The paper's",
        "140 frames over the same -30..30 degrees covered 75-101 m2 (Table I); this preset's camera, 2.8 m above",
        "the ground at boom 20 degrees, sees about 30 m2, so its s/m2 is measured over less than half the area.",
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
        "whole command (`inspect survey ...` under /usr/bin/time) adds Python's start-up, imports and exit (about 1 s).",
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
        "BA 11.1 and 9.68 s/m2. COLMAP through pycolmap on a 140-frame sweep of this kind (measured earlier on this",
        "machine, docs/../shared/notes/measured.md, not re-run here): 1,718-1,916 s for about 42 m2 (45 s/m2), sparse",
        "points 0.27-0.34 cm median and 5.0-5.4 cm standard deviation after aligning its cameras to the truth.",
        "",
    ]
    L += _robust_md(results)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(L) + "\n")
    (path.parent / "survey.json").write_text(json.dumps(results, indent=1) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="*", default=list(SCENES))
    ap.add_argument(
        "--full", nargs="*", default=["smooth-slope", "flat"], help="Scenes that also run --ba full."
    )
    ap.add_argument("--sites", type=Path, default=Path("/work/tmp-sites"))
    ap.add_argument("--work", type=Path, default=Path("/work/tmp-sites/bench-survey"))
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks" / "survey.md")
    ap.add_argument(
        "--render", action="store_true", help="Only rewrite the table from docs/benchmarks/survey.json."
    )
    ap.add_argument(
        "--robust", action="store_true", help="Also run the robustness site (10 %% blur, 5 %% dust)."
    )
    a = ap.parse_args()
    results = {}
    prev = a.out.parent / "survey.json"
    if prev.is_file():
        results = {k: v for k, v in json.loads(prev.read_text()).items() if k in SCENES or k == ROBUST}
    if a.render:
        write_md(results, a.out)
        return 0
    for scene in a.scenes:
        site = _site(a.sites, scene)
        work = a.work / scene
        work.mkdir(parents=True, exist_ok=True)
        results[scene] = bench_scene(site, work, scene in a.full)
        write_md(results, a.out)
    if a.robust:
        work = a.work / "robust"
        work.mkdir(parents=True, exist_ok=True)
        results[ROBUST] = bench_robust(robust_site(a.sites), work)
        write_md(results, a.out)
    print(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
