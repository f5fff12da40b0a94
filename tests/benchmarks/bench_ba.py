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

It writes docs/benchmarks/ba.md (``--out``) and the step-one table of docs/ba.md (``--doc``, between its
``bench_ba.py step-one table`` markers); ``-`` skips either. The step-one table alone, about a minute:

    .venv/bin/python tests/benchmarks/bench_ba.py --only step1:numpy,step1:numpy@2threads,step1:gtsam,step1:pycolmap --out -
"""

from __future__ import annotations

import argparse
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


def _z_path(name: str) -> Path:
    """Where stage ``name`` (the full row name, ``two_step@1worker`` too) leaves its points' z."""
    return Path(f"/tmp/bench_ba_{name}_z.npy")


def stage(name: str, n_dense: int) -> dict:
    """Run the row ``name``; its variant after ``@`` is set by the caller's environment only."""
    out: dict = {"stage": name}
    kind = name.split("@")[0]
    if kind.startswith("step1:"):
        backend = kind.split(":")[1]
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
        cfg = ba.BAConfig(workers=int(workers) if workers else None)
        out["workers"] = ba.resolve_workers(cfg.workers, len(prob.obs))
        c0, t0 = time.process_time(), time.perf_counter()
        if kind == "two_step":
            r = ba.two_step(prob, cfg, pose_points=np.arange(SPARSE))
        else:
            r = ba.full_ba(prob, cfg)
        out["seconds"] = time.perf_counter() - t0
        out["cpu_seconds"] = time.process_time() - c0
        out["step_seconds"] = r.seconds
        out["rms_px"] = r.rms_px
        out["poses"] = _pose_stats(r.T_vehicle_left, T_true)
        out["z"] = _z_stats(r.points, X_true, r.point_cov)
        np.save(_z_path(name), r.points[:, 2])
    out["finished_utc"] = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
    out["load_avg_1min"] = os.getloadavg()[0]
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
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "ba.md"), help="'-': not written")
    ap.add_argument(
        "--doc",
        default=str(ROOT / "docs" / "ba.md"),
        help="its step-one table is rewritten; '-': not written",
    )
    ap.add_argument("--note", default="", help="markdown file appended to the table (which run, what load)")
    ap.add_argument("--write-only", action="store_true", help="only rewrite --out from --results")
    a = ap.parse_args()
    note = Path(a.note).read_text() if a.note else ""
    if a.stage:
        print(json.dumps(stage(a.stage, a.dense)))
        return
    if a.write_only:
        _write(json.loads(Path(a.results).read_text()), a, note)
        return
    skip = set(a.skip.split(",")) if a.skip else set()
    one = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    commit = _commit()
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
        results[name] = {**_run(name, a.dense, env), "commit": commit}
        print(f"{name}: {time.perf_counter() - t:.1f} s wall (incl. problem generation)", file=sys.stderr)
        print(json.dumps(results[name]), file=sys.stderr)
    Path(a.results).write_text(json.dumps(results))
    _write(results, a, note)


def _commit() -> str:
    """The checked-out commit, ``+changes`` when inspect_cli/ or tests/ differ from it."""
    git = ["git", "-C", str(ROOT)]
    head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False)
    dirty = subprocess.run(
        [*git, "status", "--porcelain", "inspect_cli", "tests"], capture_output=True, text=True, check=False
    )
    return (head.stdout.strip() or "unknown") + ("+changes" if dirty.stdout.strip() else "")


def _write(results: dict, a: argparse.Namespace, note: str) -> None:
    if a.out != "-":
        write_md(results, a.dense, Path(a.out), note)
    if a.doc != "-":
        write_doc_table(results, Path(a.doc))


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
        z2 = np.load(_z_path(k))
        zf = np.load(_z_path("full"))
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


DOC_BEGIN = "<!-- bench_ba.py step-one table: written by tests/benchmarks/bench_ba.py, not by hand -->"
DOC_END = "<!-- end of the bench_ba.py step-one table -->"
DOC_ROWS = (
    ("step1:numpy", "numpy (default)"),
    ("step1:numpy@2threads", "numpy, 2 BLAS threads"),
    ("step1:gtsam", "gtsam"),
    ("step1:pycolmap", "pycolmap"),
)


def write_doc_table(results: dict, path: Path) -> None:
    """Rewrite the step-one table of docs/ba.md (between ``DOC_BEGIN`` and ``DOC_END``) from ``results``."""
    text = path.read_text()
    if DOC_BEGIN not in text or DOC_END not in text:
        raise SystemExit(f"{path}: no step-one table markers ({DOC_BEGIN!r} ... {DOC_END!r})")
    rows = [(k, label, results[k]) for k, label in DOC_ROWS if k in results and "error" not in results[k]]
    if not rows:
        print(f"{path}: no step-one results, table left as it is", file=sys.stderr)
        return
    r0 = rows[0][2]
    lines = [
        DOC_BEGIN,
        f"{r0['points']:,} points, {r0['observations']:,} observations on {FRAMES} frames, 3 % outliers; one "
        "BLAS thread unless said. RMS: step one's inliers (the readings' row: every observation in front "
        "of its camera).",
        "",
        "| backend | wall s | CPU s | RMS px | relative rot / trans between frames | whole-sweep rot (gauge) "
        "| outliers flagged |",
        "|---|---|---|---|---|---|---|",
    ]
    for _, label, r in rows:
        p = r["poses"]
        lines.append(
            f"| {label} | {r['seconds']:.2f} | {r['cpu_seconds']:.2f} | {r['rms_px']['poses']:.3f} | "
            f"{p['rel_rot_deg']:.3f} deg / {p['rel_trans_mm']:.1f} mm | {p['abs_rot_deg']:.2f} deg | "
            f"{100 * r['outliers_flagged']:.1f} % |"
        )
    i = r0["initial"]
    lines += [
        f"| joint readings | | | {r0['rms_px']['initial']:.0f} (initial) | {i['rel_rot_deg']:.1f} deg / "
        f"{i['rel_trans_mm']:.0f} mm | {i['abs_rot_deg']:.1f} deg | |",
        "",
        "Measured "
        + "; ".join(
            f"`{k}` {r['finished_utc']} UTC at 1-min load {r['load_avg_1min']:.1f}, commit {r.get('commit', 'unknown')}"
            for k, _, r in rows
        )
        + " (2 shared cores: wall seconds grow with the load, CPU seconds are the process's own).",
        DOC_END,
    ]
    head, rest = text.split(DOC_BEGIN, 1)
    tail = rest.split(DOC_END, 1)[1]
    path.write_text(head + "\n".join(lines) + tail)
    print(f"wrote the step-one table of {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
