"""Benchmark of the two-step bundle adjustment at the standard survey's size; writes docs/benchmarks/ba.md.

Geometry: the simulator's true rig sweeping 140 stereo frames over -30..30 degrees of swing at boom 20
degrees (the standard preset's sweep), joint readings with the paper's errors (swing 2 deg, boom 0.1 deg),
0.3 px pixel noise and 3 % gross outliers. Step one gets 4,000 points tracked over ~15 stereo frames
(~30 observations each, as the FAST features of the pose step); step two adds dense points seen in 3 stereo
frames (6 observations each). The same tracks go to every backend and to the full BA.

Each measurement runs in its own process so that its peak memory (``ru_maxrss``) is its own. Everything
runs with one BLAS thread; step two of the two-step BA (triangulation and point refinement) runs its
chunks of points on ``workers`` threads (default: the cores, at most 4: 2 here), and once more on one
(row ``two_step@1worker``, for the CPU-seconds comparison):

    .venv/bin/python tests/benchmarks/bench_ba.py                # 1.5 M dense points
    .venv/bin/python tests/benchmarks/bench_ba.py --dense 200000 # quicker
    .venv/bin/python tests/benchmarks/bench_ba.py --only two_step,two_step@1worker  # full from before
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from ba_synthetic import make_problem  # noqa: E402

from inspect_cli.geometry import invert, pose_error  # noqa: E402
from inspect_cli.survey import ba  # noqa: E402
from inspect_cli.survey.types import BAProblem, Observations  # noqa: E402

FRAMES = 140
SPARSE = 4000
SWEEP = (-30.0, 30.0)


def _sparse():
    return make_problem(
        frames=FRAMES, points=SPARSE, swing_range_deg=SWEEP, max_views=30, min_views=3, seed=0, point_seed=1
    )


def _combined(n_dense: int):
    """Sparse (first SPARSE points) + dense points of the same sweep in one problem."""
    s = _sparse()
    d = make_problem(
        frames=FRAMES, points=n_dense, swing_range_deg=SWEEP, max_views=6, min_views=2, seed=0, point_seed=2
    )
    a, b = s.problem.obs, d.problem.obs
    P = len(s.X_true)
    obs = Observations.concat([a, b], [0, P])
    p = s.problem
    prob = BAProblem(
        p.left,
        p.right,
        p.T_right_left,
        p.T_vehicle_left_init,
        p.pose_prior_cov,
        np.r_[p.points_init, d.problem.points_init],
        obs,
    )
    return prob, s.T_true, np.r_[s.X_true, d.X_true]


def _pose_stats(T, T_true) -> dict:
    rot, tr = pose_error(T, T_true)
    rr, rt = pose_error(invert(T[:-1]) @ T[1:], invert(T_true[:-1]) @ T_true[1:])
    return {
        "abs_rot_deg": float(np.median(rot)),
        "abs_trans_mm": float(1000 * np.median(tr)),
        "rel_rot_deg": float(np.median(rr)),
        "rel_trans_mm": float(1000 * np.median(rt)),
    }


def _z_stats(X, X_true, cov=None) -> dict:
    dz = X[:, 2] - X_true[:, 2]
    ok = np.isfinite(dz)
    out = {
        "median_abs_dz_cm": float(100 * np.median(np.abs(dz[ok]))),
        "std_dz_cm": float(100 * np.std(dz[ok])),
        "p95_abs_dz_cm": float(100 * np.percentile(np.abs(dz[ok]), 95)),
        "points_ok": int(ok.sum()),
    }
    if cov is not None:
        # as the survey keeps them: a reported elevation sigma of 5 cm or better
        good = ok & (np.sqrt(np.abs(cov[:, 2, 2])) <= 0.05)
        out["kept_sigma5cm"] = int(good.sum())
        out["std_dz_kept_cm"] = float(100 * np.std(dz[good]))
        out["median_abs_dz_kept_cm"] = float(100 * np.median(np.abs(dz[good])))
    return out


def stage(name: str, n_dense: int) -> dict:
    out: dict = {"stage": name}
    if name.startswith("step1:"):
        backend = name.split(":")[1]
        s = _sparse()
        out["observations"] = len(s.problem.obs)
        out["points"] = len(s.X_true)
        out["initial"] = _pose_stats(s.problem.T_vehicle_left_init, s.T_true)
        c0, t0 = time.process_time(), time.perf_counter()
        r = ba.bundle_adjust_poses(s.problem, ba.BAConfig(backend=backend))
        out["seconds"] = time.perf_counter() - t0
        out["cpu_seconds"] = time.process_time() - c0
        out["rms_px"] = r.rms_px
        out["poses"] = _pose_stats(r.T_vehicle_left, s.T_true)
        out["outliers_flagged"] = float((~r.inlier[s.outlier]).mean())
    else:
        prob, T_true, X_true = _combined(n_dense)
        out["observations"] = len(prob.obs)
        out["points"] = len(X_true)
        workers = os.environ.get("BENCH_BA_WORKERS")
        if workers:  # two_step takes no thread count: fix it on the step-two functions it calls
            for fn in ("triangulate", "refine_points"):
                setattr(ba, fn, functools.partial(getattr(ba, fn), workers=int(workers)))
        out["workers"] = int(workers) if workers else ba.resolve_workers(None, len(prob.obs))
        c0, t0 = time.process_time(), time.perf_counter()
        if name == "two_step":
            r = ba.two_step(prob, ba.BAConfig(), pose_points=np.arange(SPARSE))
        else:
            r = ba.full_ba(prob, ba.BAConfig())
        out["seconds"] = time.perf_counter() - t0
        out["cpu_seconds"] = time.process_time() - c0
        out["finished_utc"] = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
        out["load_avg_1min"] = os.getloadavg()[0]
        out["step_seconds"] = r.seconds
        out["rms_px"] = r.rms_px
        out["poses"] = _pose_stats(r.T_vehicle_left, T_true)
        out["z"] = _z_stats(r.points, X_true, r.point_cov)
        np.save(f"/tmp/bench_ba_{name}_z.npy", r.points[:, 2])
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def _run(name: str, n_dense: int, env: dict | None = None) -> dict:
    cmd = [sys.executable, __file__, "--stage", name, "--dense", str(n_dense)]
    res = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})}, check=False)
    if res.returncode != 0:
        return {"stage": name, "error": res.stderr.strip().splitlines()[-1] if res.stderr else "failed"}
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--stage")
    ap.add_argument("--dense", type=int, default=1_500_000)
    ap.add_argument("--skip", default="", help="comma-separated stages to skip (e.g. step1:gtsam,full)")
    ap.add_argument(
        "--only", default="", help="comma-separated stages to (re)run; the others come from --results"
    )
    ap.add_argument("--results", default="/tmp/bench_ba_results.json", help="stage results kept between runs")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "ba.md"))
    ap.add_argument("--note", default="", help="markdown file appended to the table (which run, what load)")
    ap.add_argument("--write-only", action="store_true", help="only rewrite --out from --results")
    a = ap.parse_args()
    note = Path(a.note).read_text() if a.note else ""
    if a.stage:
        print(json.dumps(stage(a.stage, a.dense)))
        return
    if a.write_only:
        write_md(json.loads(Path(a.results).read_text()), a.dense, Path(a.out), note)
        return
    skip = set(a.skip.split(",")) if a.skip else set()
    one = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    results = {}
    only = set(a.only.split(",")) if a.only else None
    if only is not None and Path(a.results).exists():
        results = json.loads(Path(a.results).read_text())
    for name, env in [
        ("step1:numpy", one),
        ("step1:numpy@2threads", {}),
        ("step1:gtsam", one),
        ("step1:pycolmap", one),
        ("two_step", one),
        ("two_step@1worker", {**one, "BENCH_BA_WORKERS": "1"}),
        ("full", one),
    ]:
        if name in skip or (only is not None and name not in only):
            continue
        t = time.perf_counter()
        results[name] = _run(name.split("@")[0], a.dense, env)
        print(f"{name}: {time.perf_counter() - t:.1f} s wall (incl. problem generation)", file=sys.stderr)
        print(json.dumps(results[name]), file=sys.stderr)
    Path(a.results).write_text(json.dumps(results))
    write_md(results, a.dense, Path(a.out), note)


def _f(x, fmt="{:.2f}"):
    return "n/a" if x is None else fmt.format(x)


def write_md(results: dict, n_dense: int, path: Path, note: str = "") -> None:
    load = os.getloadavg()
    lines = [
        "# Bundle adjustment benchmark",
        "",
        f"Reproduce: `.venv/bin/python tests/benchmarks/bench_ba.py --dense {n_dense}` "
        f"(synthetic tracks on the true rig's {FRAMES}-frame sweep, see the script's docstring).",
        f"Machine: 2 cores, shared; load average when this file was written {load[0]:.1f} / {load[1]:.1f} / "
        f"{load[2]:.1f} (wall times on a loaded machine are inflated; CPU seconds are the process's own).",
        "With `--only`, the other rows are kept from the previous run (`--results`).",
        "Rows with a recorded run: "
        + (
            "; ".join(
                f"`{k}` finished {r['finished_utc']} UTC at 1-min load {r['load_avg_1min']:.1f}"
                for k, r in results.items()
                if "finished_utc" in r
            )
            or "none"
        )
        + ".",
        "",
        "## Step one (poses + sampled points), per backend, same tracks",
        "",
        "| backend | obs | wall s | CPU s | RMS px | abs rot deg | abs trans mm | rel rot deg | rel trans mm | outliers flagged | peak MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    init = None
    for k, r in results.items():
        if not k.startswith("step1") or "error" in r:
            continue
        init = r["initial"]
        p = r["poses"]
        lines.append(
            f"| {k.split(':')[1]} | {r['observations']} | {r['seconds']:.2f} | {r['cpu_seconds']:.2f} | {r['rms_px']['poses']:.3f} | "
            f"{p['abs_rot_deg']:.3f} | {p['abs_trans_mm']:.1f} | {p['rel_rot_deg']:.4f} | {p['rel_trans_mm']:.2f} | "
            f"{100 * r['outliers_flagged']:.1f} % | {r['peak_rss_mb']:.0f} |"
        )
    if init:
        lines.append(
            f"| (joint readings) | | | | | {init['abs_rot_deg']:.3f} | {init['abs_trans_mm']:.1f} | {init['rel_rot_deg']:.4f} | {init['rel_trans_mm']:.2f} | | |"
        )
    for k, r in results.items():
        if "error" in r:
            lines.append(f"\n`{k}` failed: {r['error']}")
    lines += [
        "",
        "## Two-step vs full BA (numpy backend, 1 BLAS thread), same tracks",
        "",
        "Step two of the two-step BA runs its chunks of points on `workers` threads (`two_step`: the default, "
        "2 on this machine; `two_step@1worker`: one); the full BA has no such independent parts.",
        "",
        "| method | workers | points | obs | wall s | CPU s | steps (s) | median abs dz cm | std dz cm | p95 abs dz cm | kept (sigma_z <= 5 cm): n, median, std cm | peak MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k in ("two_step", "two_step@1worker", "full"):
        r = results.get(k)
        if not r or "error" in r:
            continue
        steps = ", ".join(f"{a} {b:.2f}" for a, b in r["step_seconds"].items())
        z = r["z"]
        kept = (
            f"{z['kept_sigma5cm']}, {z['median_abs_dz_kept_cm']:.4f}, {z['std_dz_kept_cm']:.3f}"
            if "kept_sigma5cm" in z
            else "n/a"
        )
        lines.append(
            f"| {k} | {r.get('workers', 1 if k == 'full' else 'n/a')} | {r['points']} | {r['observations']} | {r['seconds']:.2f} | {r['cpu_seconds']:.2f} | {steps} | "
            f"{z['median_abs_dz_cm']:.4f} | {z['std_dz_cm']:.3f} | {_f(z.get('p95_abs_dz_cm'), '{:.3f}')} | {kept} | {r['peak_rss_mb']:.0f} |"
        )
    fu = results.get("full")
    for k in ("two_step", "two_step@1worker"):
        ts = results.get(k)
        if not (ts and fu and "error" not in ts and "error" not in fu):
            continue
        z2 = np.load(f"/tmp/bench_ba_{k.split('@')[0]}_z.npy")
        zf = np.load("/tmp/bench_ba_full_z.npy")
        ok = np.isfinite(z2) & np.isfinite(zf)
        lines += [
            "",
            f"Speed-up of `{k}` over full BA: **{fu['seconds'] / ts['seconds']:.1f}x** wall, "
            f"{fu['cpu_seconds'] / ts['cpu_seconds']:.1f}x CPU (paper: 17x; target 20x). Difference of the median "
            f"absolute elevation errors: {abs(ts['z']['median_abs_dz_cm'] - fu['z']['median_abs_dz_cm']):.4f} cm "
            f"(target 0.05 cm); per point, median |z_two-step - z_full| = {100 * np.median(np.abs(z2[ok] - zf[ok])):.4f} cm.",
        ]
    if note:
        lines += ["", note.strip()]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
