"""Benchmark of the LiDAR elevation prior: fusion speed and accuracy against simulator truth.

Run: ``.venv/bin/python tests/benchmarks/bench_prior.py [--preset standard|tiny] [--sites DIR] [--quick]``
Writes docs/benchmarks/prior.md; every figure in it, the reading below the table included, comes from this run.

Speed: a synthetic stream of realistic size (two 64-beam x 1024 LiDARs at 10 Hz cast onto a sloped
plane from the nominal rig during a swing sweep, 13.1 M returns = 10 s of data), fused (a) in memory
with ``fuse`` and (b) end to end with ``run`` from PCD files (reading, posing, body boxes, fusion,
gap filling, writing). Wall and CPU seconds are both reported: the machine is shared.

Accuracy: the four Table II scenes, each the site ``inspect simulate --scene S --preset P --seed 0``
(sites.py: made once under the sites root and reused; the survey, its repeats and COLMAP's comparison
measure on the same sites).
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sites import INSPECT, SiteSpec, add_sites_argument, provision_all, sites_root  # noqa: E402
from stamp import header, stamped  # noqa: E402

from inspect_cli.io.dem import Grid, read_dem  # noqa: E402
from inspect_cli.kinematics import T_vehicle_sensor, joints_from_readings  # noqa: E402
from inspect_cli.prior import PriorConfig, fuse, run  # noqa: E402
from inspect_cli.rig import load_rig  # noqa: E402
from inspect_cli.simulate.rigs import nominal_rig  # noqa: E402

SCENES = ("smooth-slope", "crater-slope", "uneven-slope", "flat")
PAPER = {  # Table II, "LiDAR only", cm
    "smooth-slope": (2.7, 6.0),
    "crater-slope": (1.4, 5.9),
    "uneven-slope": (0.8, 8.8),
    "flat": (3.0, 4.2),
}
RATE_REAL = 2 * 64 * 1024 * 10  # returns per second of two 64-beam LiDARs at 10 Hz (1.31 M/s)


def _rays(beams: int, azimuths: int) -> np.ndarray:
    el = np.radians(np.linspace(-22.5, 22.5, beams))
    az = np.linspace(-np.pi, np.pi, azimuths, endpoint=False)
    E, A = np.meshgrid(el, az, indexing="ij")
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)


def stream(seconds: float, rng: np.random.Generator):
    """Scans of both LiDARs at 10 Hz during a swing sweep, cast onto z = 0.1 x (sensor frame, ranges noisy)."""
    rig = nominal_rig()
    rays = _rays(64, 1024)
    n_scans = int(round(seconds * 10))
    for k in range(n_scans):
        swing = -30.0 + 60.0 * k / max(1, n_scans - 1)
        j = joints_from_readings(rig, [swing], [20.0], [10.0], [-100.0])
        for sensor in ("lidar_boom", "lidar_cabin"):
            T = T_vehicle_sensor(rig, j, sensor)[0]
            d = rays @ T[:3, :3].T
            o = T[:3, 3]
            with np.errstate(divide="ignore", invalid="ignore"):
                r = (0.1 * o[0] - o[2]) / (d[:, 2] - 0.1 * d[:, 0])
            # Sky and far rays come back as NaN, as a driver reports no return.
            r = np.where((r > 0.3) & (r < 60.0), r + rng.normal(0, 0.03, r.size), np.nan)
            yield k / 10.0, sensor, swing, rays * r[:, None], T


def bench_fuse(seconds: float) -> dict:
    rng = np.random.default_rng(0)
    pts, ts = [], []
    for t, _, _, p_s, T in stream(seconds, rng):
        ok = np.isfinite(p_s[:, 0])
        pts.append(p_s[ok] @ T[:3, :3].T + T[:3, 3])
        ts.append(np.full(ok.sum(), t))
    p = np.concatenate(pts)
    t = np.concatenate(ts)
    del pts, ts
    grid = Grid.covering(-15.0, 15.0, -15.0, 15.0, 0.1)
    walls, cpus = [], []
    for _ in range(5):
        w, c = time.perf_counter(), time.process_time()
        _, st = fuse(p, 0.03**2, t, grid, PriorConfig())
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    # Best of five for each clock: the machine is shared, and other jobs only ever add time.
    return {
        "points": len(p),
        "data_s": seconds,
        "wall_s": min(walls),
        "cpu_s": min(cpus),
        "used": st.points_used,
        "roi": st.rejected["roi"],
        "gate": st.rejected["gate"],
        "windows": st.windows,
    }


def bench_end_to_end(seconds: float) -> dict:
    from inspect_cli.io.pcd import write_pcd
    from inspect_cli.io.tables import SCAN_COLUMNS, write_table
    from inspect_cli.rig import save_rig

    rng = np.random.default_rng(1)
    with tempfile.TemporaryDirectory(dir=os.environ.get("TMPDIR", "/tmp")) as tmp:
        root = Path(tmp) / "site"
        (root / "survey" / "lidar").mkdir(parents=True)
        (root / "site.yaml").write_text("schema_version: 1\nname: stream\ncrs: null\n")
        save_rig(nominal_rig(), root / "rig.yaml")
        rows = []
        n = 0
        for t, sensor, swing, p_s, _ in stream(seconds, rng):
            name = f"{sensor}_{len(rows):05d}.pcd"
            write_pcd(
                root / "survey" / "lidar" / name,
                {
                    "x": p_s[:, 0],
                    "y": p_s[:, 1],
                    "z": p_s[:, 2],
                    "intensity": np.ones(len(p_s)),
                    "ring": np.zeros(len(p_s)),
                },
            )
            n += len(p_s)
            rows.append([len(rows), t, sensor, name, swing, 20.0, 10.0, -100.0])
        write_table(root / "survey" / "lidar" / "scans.csv", SCAN_COLUMNS, rows)
        w, c = time.perf_counter(), time.process_time()
        r = run(root, nominal_rig(), PriorConfig(roi=(-15.0, 15.0, -15.0, 15.0)), root / "prior.tif")
        w, c = time.perf_counter() - w, time.process_time() - c
    return {
        "points": r.points_in,
        "data_s": seconds,
        "wall_s": w,
        "cpu_s": c,
        "timing": r.timing_s,
        "rejected": r.rejected,
        "scans": r.scans,
    }


def accuracy(site: Path, rig_file: str, config: PriorConfig) -> dict:
    from inspect_cli.site import load_site

    s = load_site(site)
    rig = load_rig(site / rig_file)
    w, c = time.perf_counter(), time.process_time()
    r = run(s, rig, config, None)
    w, c = time.perf_counter() - w, time.process_time() - c
    truth = read_dem(s.truth_dir / "asbuilt.tif")
    m = r.map
    X, Y = m.grid.centers()
    zt = truth.grid.sample(truth.elevation, X, Y)  # truth at the cell centres
    out = {
        "points": r.points_in,
        "wall_s": w,
        "cpu_s": c,
        "fuse_s": r.timing_s["fuse"],
        "rejected": r.rejected,
    }
    for name, sel in (("obs", m.observed), ("all", np.isfinite(m.var_m2))):
        sel = sel & np.isfinite(zt)
        e = (m.mean_m - zt)[sel]
        out[name] = {
            "cells": int(sel.sum()),
            "coverage": float(sel.mean()),
            "median_abs_cm": 100 * float(np.median(np.abs(e))),
            "std_cm": 100 * float(e.std()),
            "mean_cm": 100 * float(e.mean()),
            "p99_abs_cm": 100 * float(np.percentile(np.abs(e), 99)),
            # Is sigma honest? Share of measured cells whose error is within 3 of their sigmas.
            "within_3sigma": float(np.mean(np.abs(e) <= 3 * np.sqrt(m.var_m2[sel]))),
        }
    return out


CONFIGS = (
    ("truth/rig.yaml", PriorConfig(), "calibrated (true) rig, defaults"),
    ("truth/rig.yaml", PriorConfig(gate=6.0), "calibrated (true) rig, --gate 6"),
    ("rig.yaml", PriorConfig(), "nominal (CAD) rig, defaults"),
)


def site_facts(site: Path) -> dict:
    """What the reading below the table quotes of a site: its swing-encoder noise, ROI and nominal rig's error."""
    import json
    import subprocess

    import yaml

    doc = yaml.safe_load((site / "site.yaml").read_text())
    r = subprocess.run(
        [
            INSPECT,
            "-q",
            "calibrate",
            "diff",
            str(site / "truth" / "rig.yaml"),
            str(site / "rig.yaml"),
            "--json",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    d = {t["name"]: t for t in json.loads(r.stdout)["transforms"]}
    lid = [d[n] for n in ("T_boom_lidar_boom", "T_cabin_lidar_cabin") if n in d]
    return {
        "swing_sigma_deg": doc["simulated"]["swing_sigma_deg"],
        "roi_x_m": (doc["roi_vehicle_m"]["xmin"], doc["roi_vehicle_m"]["xmax"]),
        "nominal_lidar_deg": [t["rotation_deg"] for t in lid],
        "nominal_lidar_cm": [100 * t["translation_m"] for t in lid],
    }


def _span(vals, fmt: str) -> str:
    lo, hi = min(vals), max(vals)
    return format(lo, fmt) if format(lo, fmt) == format(hi, fmt) else f"{format(lo, fmt)}-{format(hi, fmt)}"


def reading(rows: list, facts: dict) -> list[str]:
    """The paragraph under the accuracy table, every figure in it taken from ``rows`` and ``facts``."""
    by = {(scene, label): a["obs"] for scene, _, label, a in rows}
    scenes = list(dict.fromkeys(scene for scene, *_ in rows))
    slopes = [s for s in scenes if s != "flat"]
    cal, gate, nom = (c[2] for c in CONFIGS)
    L = []
    above = [
        f"{s} {name} {by[s, cal][key]:.2f} against {PAPER[s][i]}"
        for s in scenes
        for i, (name, key) in enumerate((("median", "median_abs_cm"), ("std", "std_cm")))
        if by[s, cal][key] >= PAPER[s][i]
    ]
    n = 2 * len(scenes)
    if not above:
        L.append(
            f"Reading: with a calibrated rig the LiDAR-only DEM's median and standard deviation are below the paper's "
            f"LiDAR-only figures on every scene ({n} of {n} figures; the simulator is kinder: the machine is exactly its "
            "boxes, range noise is Gaussian, the truth is the very surface the rays hit, and the paper's reference "
            "is a total station)."
        )
    else:
        L.append(
            f"Reading: with a calibrated rig the LiDAR-only DEM's median and standard deviation are below the paper's "
            f"LiDAR-only figures in {n - len(above)} of {n} (not: {'; '.join(above)})."
        )
    sig = facts["swing_sigma_deg"]
    x0, x1 = facts["roi_x_m"]
    shift = [100 * x * np.tan(np.radians(sig)) for x in (x0, x1)]
    L.append(
        f"Spread remains from the {sig:g} degree swing-encoder noise per reading, which moves a whole scan "
        f"{shift[0]:.0f}-{shift[1]:.0f} cm sideways across the ROI ({x0:g}-{x1:g} m out) and so biases slopes scan by scan."
    )
    if slopes:
        w = [by[s, cal]["within_3sigma"] for s in slopes]
        flat = f" ({100 * by['flat', cal]['within_3sigma']:.0f} % on flat)" if "flat" in scenes else ""
        verdict = "optimistic on the slopes" if max(w) < 0.99 else "about right on the slopes"
        L.append(
            f"The posterior sigma is {verdict}: {_span([100 * v for v in w], '.0f')} % of measured cells lie within "
            f"3 sigma{flat}, where an honest sigma gives 99.7 %."
        )
        better = [s for s in slopes if by[s, gate]["std_cm"] < by[s, cal]["std_cm"]]
        detail = ", ".join(
            f"{s} {by[s, cal]['std_cm']:.2f} -> {by[s, gate]['std_cm']:.2f} cm" for s in slopes
        )
        L.append(
            f"`--gate 6` lowers the standard deviation on {len(better)} of {len(slopes)} slopes ({detail})."
        )
    means = [by[s, nom]["mean_cm"] for s in scenes]
    where = "low on every scene" if max(means) < 0 else "off"
    L.append(
        f"With the uncalibrated nominal rig (its LiDAR mounts {_span(facts['nominal_lidar_deg'], '.1f')} deg / "
        f"{_span(facts['nominal_lidar_cm'], '.1f')} cm from the truth, `inspect calibrate diff`) the map is {where}: "
        f"mean error {_span([abs(m) for m in means], '.1f')} cm; the LiDAR extrinsics must be calibrated before the "
        "prior is worth seeding anything with."
    )
    return [" ".join(L)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--preset", default="standard", choices=["tiny", "standard"], help="Preset of the scenes' sites."
    )
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    ap.add_argument("--quick", action="store_true", help="1 s streams, skip the accuracy runs")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks" / "prior.md")
    add_sites_argument(ap)
    args = ap.parse_args()
    specs = [] if args.quick else [SiteSpec(s, args.preset, 0) for s in args.scenes]
    root = sites_root(args.sites)
    if args.dry_run:
        provision_all(specs, root, dry_run=True)
        print(f"write {args.out}")
        return 0
    head = header()
    sites = provision_all(specs, root)
    secs = 1.0 if args.quick else 10.0
    f = bench_fuse(secs)
    e = bench_end_to_end(1.0 if args.quick else 5.0)
    rows = []
    for spec, site in sites.items():
        for rig_file, cfg, label in CONFIGS:
            a = accuracy(site, rig_file, cfg)
            rows.append((spec.scene, spec.name, label, a))
            print(spec.scene, label, a["obs"], file=sys.stderr)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    reproduce = "" if args.preset == "standard" else f" --preset {args.preset}"
    reproduce += "" if args.scenes == list(SCENES) else " --scenes " + " ".join(args.scenes)
    reproduce += " --quick" if args.quick else ""
    lines = stamped("## LiDAR elevation prior (`inspect prior`)", head) + [
        f"Reproduce: `.venv/bin/python tests/benchmarks/bench_prior.py{reproduce}` (writes this file). Wall times",
        "move with the machine's load (in the stamp); CPU seconds (this process) are the steadier figure.",
        "",
        "### Speed",
        "",
        f"Target: 13.1 M points/s = 10x real time for two 64-beam x 1024 LiDARs at 10 Hz ({RATE_REAL / 1e6:.2f} M/s).",
        "",
        "`points` counts returns (sky rays, which a driver reports as no return, are dropped before `fuse` and",
        "counted as `nan` by `run`). x real time = seconds of LiDAR data per second of processing.",
        "",
        "| what | points | wall s | CPU s | M points/s (wall) | M points/s (CPU) | x real time (wall / CPU) |",
        "|---|---:|---:|---:|---:|---:|---:|",
        f"| `fuse` in memory ({secs:.0f} s of data, 0.1 m cells, 30 x 30 m; best of 5) | {f['points']:,} | {f['wall_s']:.2f} "
        f"| {f['cpu_s']:.2f} | {f['points'] / f['wall_s'] / 1e6:.1f} | {f['points'] / f['cpu_s'] / 1e6:.1f} "
        f"| {f['data_s'] / f['wall_s']:.0f} / {f['data_s'] / f['cpu_s']:.0f} |",
        f"| `run` end to end from PCD ({e['data_s']:.0f} s of data, {e['scans']} scans: read, pose, body boxes, fuse, fill, write) "
        f"| {e['points']:,} | {e['wall_s']:.2f} | {e['cpu_s']:.2f} | {e['points'] / e['wall_s'] / 1e6:.1f} "
        f"| {e['points'] / e['cpu_s'] / 1e6:.1f} | {e['data_s'] / e['wall_s']:.1f} / {e['data_s'] / e['cpu_s']:.1f} |",
        "",
        "End-to-end wall seconds by step: "
        + ", ".join(f"{k} {v:.2f}" for k, v in e["timing"].items())
        + f". Fusion-only run: {f['windows']} windows, {f['used']:,} points used, {f['roi']:,} outside the grid, "
        f"{f['gate']:,} gated. Peak RSS of the benchmark process: {rss_mb:.0f} MB.",
        "",
    ]
    if rows:
        lines += [
            "### Accuracy against truth/asbuilt.tif (Table II scenes)",
            "",
            "Error = DEM - truth sampled at the cell centres (`Grid.sample`), over cells measured by the LiDARs",
            "inside the site's ROI (filled cells excluded; the `all` columns include them). Median of |error| and",
            "standard deviation of the error, cm, beside the paper's 'LiDAR only' row (Table II: the paper's ground",
            "truth is a scanning total station; ours is the simulator's as-built surface).",
            "",
            "| scene | site | rig, options | coverage | median cm | std cm | paper median | paper std | p99 cm | within 3 sigma | all: median / std cm | s (wall) | fuse s |",
            "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for scene, kind, label, a in rows:
            o, al = a["obs"], a["all"]
            pm, ps = PAPER[scene]
            lines.append(
                f"| {scene} | {kind} | {label} | {o['coverage']:.1%} | {o['median_abs_cm']:.2f} | {o['std_cm']:.2f} | {pm} | {ps} "
                f"| {o['p99_abs_cm']:.1f} | {o['within_3sigma']:.0%} | {al['median_abs_cm']:.2f} / {al['std_cm']:.2f} "
                f"| {a['wall_s']:.1f} | {a['fuse_s']:.1f} |"
            )
        lines += [
            "",
            "Sites: `inspect simulate --scene S --preset "
            + args.preset
            + " --seed 0` (the site column; made once under the sites root by tests/benchmarks/sites.py).",
            "Rigs: `truth/rig.yaml` stands for a perfect calibration; `rig.yaml` is the nominal CAD rig.",
            "",
            *reading(rows, site_facts(next(iter(sites.values())))),
            "",
            "Points rejected per site (calibrated rig, defaults): "
            + "; ".join(
                f"{s}: {a['rejected']}" for s, _, lbl, a in rows if lbl.endswith("defaults") and "true" in lbl
            ),
            "",
        ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
