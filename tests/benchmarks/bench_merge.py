"""Cost of `inspect merge` by number of stations: seconds and peak memory for 1, 2, 4 and 8 stations.

Writes docs/benchmarks/merge.md. Run: .venv/bin/python tests/benchmarks/bench_merge.py [--stations 1 2 4 8]
[--window 16 12] [--points 300000] (a few minutes; no simulated site is needed).

The stations are tests/test_merge.py's synthetic ones made larger: windows of 16 m x 12 m at 5 cm
(76,800 cells) along a 22 deg slope with bumps, each overlapping the next by 25 %, each with its known
rigid error, 3 mm of cell noise and a cloud of ``--points`` points. Each merge runs as its own
`inspect merge` process under /usr/bin/time, so its wall time and peak memory are its own; the stage
times come from merge.json. The issue asks that the cost grow no faster than the number of cells: the
table gives seconds and memory per million cells beside the totals.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from stamp import header, stamped  # noqa: E402
from test_merge import CELL_M, E0, N0, make_station, true_report  # noqa: E402

OUT = ROOT / "docs" / "benchmarks" / "merge.md"
INSPECT = [sys.executable, "-m", "inspect_cli.cli.main"]


def bumps_along(length_m: float, width_m: float, rng: np.random.Generator) -> np.ndarray:
    """(k, 4) bumps (centre relative to E0, N0, height, width; m): one per 4 m2 of the cut."""
    k = int(length_m * width_m / 4)
    return np.column_stack(
        [
            rng.uniform(0, length_m, k),
            rng.uniform(0, width_m, k),
            rng.choice([-1, 1], k) * rng.uniform(0.12, 0.3, k),
            rng.uniform(0.5, 1.0, k),
        ]
    )


def make(root: Path, n: int, window: tuple[float, float], points: int) -> list[Path]:
    step = 0.75 * window[0]
    rng = np.random.default_rng(0)
    bumps = bumps_along(step * (n - 1) + window[0], window[1], rng)
    # make_station places station k at 6 k m along the cut; the offset moves it to `step` k.
    return [
        make_station(
            root / f"s{k + 1}",
            k,
            bumps,
            rng,
            x_offset_m=(step - 6.0) * k,
            cloud_points=points,
            window_m=window,
        )
        for k in range(n)
    ]


def merge(dirs: list[Path], out: Path) -> dict:
    cmd = ["/usr/bin/time", "-f", "MAXRSS_KB %M", *INSPECT, "-q", "merge", *map(str, dirs), "-o", str(out)]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"inspect merge failed:\n{r.stderr}")
    rss_kb = int(re.search(r"MAXRSS_KB (\d+)", r.stderr).group(1))
    m = json.loads((out / "merge.json").read_text())
    return {"wall_s": wall, "rss_mb": rss_kb / 1024, "merge": m}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stations", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--window", type=float, nargs=2, default=[16.0, 12.0], help="Station DEM size, m.")
    ap.add_argument("--points", type=int, default=300_000, help="Points in each station's cloud.")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    head = header()
    window = tuple(args.window)
    rows = []
    with tempfile.TemporaryDirectory(dir=ROOT.parent) as d:
        tmp = Path(d)
        for n in args.stations:
            dirs = make(tmp / f"n{n}", n, window, args.points)
            res = merge(dirs, tmp / f"n{n}" / "out")
            m = res["merge"]
            truth = true_report(n)
            est = np.array(
                [[s["correction"][k] for k in ("dx_m", "dy_m", "dz_m", "heading_deg")] for s in m["stations"]]
            )
            sd = np.array(
                [
                    [s["correction_sigma"][k] for k in ("dx_m", "dy_m", "dz_m", "heading_deg")]
                    for s in m["stations"]
                ]
            )
            after = [
                s["residual_after"]["std_cm"]
                for s in m["stations"]
                if s["residual_after"]["std_cm"] is not None
            ]
            rows.append(
                {
                    "n": n,
                    "input_cells": sum(s["cells"] for s in m["stations"]),
                    "cells": m["cells"],
                    "points": m["points"],
                    "wall_s": res["wall_s"],
                    "merge_s": m["seconds"],
                    "rss_mb": res["rss_mb"],
                    "t": m["timings_s"],
                    "iterations": m["coregistration"]["iterations"],
                    "overlaps": m["coregistration"]["overlaps_used"],
                    "worst_sigma": float(np.max(np.abs(est - truth) / sd)) if n > 1 else float("nan"),
                    "after_std_cm": max(after) if after else float("nan"),
                }
            )
            print(rows[-1], flush=True)
    ncells = round(window[0] / CELL_M) * round(window[1] / CELL_M)
    args_note = (
        ""
        if (args.stations, window, args.points) == ([1, 2, 4, 8], (16.0, 12.0), 300_000)
        else (
            " --stations "
            + " ".join(map(str, args.stations))
            + f" --window {window[0]:g} {window[1]:g} --points {args.points}"
        )
    )
    lines = stamped("## Merging stations (`inspect merge`)", head) + [
        f"Measured by `.venv/bin/python tests/benchmarks/bench_merge.py{args_note}`; single runs, each merge its own",
        "`inspect merge` process under `/usr/bin/time` (wall time and peak RSS of the whole command, Python's start-up",
        "and imports included; stage times from merge.json).",
        "",
        f"Stations: {window[0]:g} m x {window[1]:g} m DEMs at {CELL_M * 100:g} cm ({ncells:,} cells), {args.points:,} cloud points",
        f"each, 25 % overlap with the next along a 22 deg slope with bumps near E {E0:,.0f} N {N0:,.0f} (EPSG:3006);",
        "known rigid errors of 1-3 cm and 0.05-0.1 deg, 3 mm cell noise (tests/test_merge.py's generator).",
        "",
        "| stations | station cells | merged cells | points | wall s | merge s | read | co-register | fuse | write "
        "| co-register s per overlap | fuse s per M merged cells | peak RSS MB | iterations | worst error / sigma "
        "| residual after, std cm |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t = r["t"]
        lines.append(
            f"| {r['n']} | {r['input_cells']:,} | {r['cells']:,} | {r['points']:,} | {r['wall_s']:.2f} | {r['merge_s']:.2f} "
            f"| {t['read']:.2f} | {t['coregister']:.2f} | {t['fuse']:.2f} | {t['write']:.2f} "
            f"| {t['coregister'] / r['overlaps'] if r['overlaps'] else float('nan'):.3f} "
            f"| {t['fuse'] / (r['cells'] / 1e6):.2f} | {r['rss_mb']:.0f} | {r['iterations']} "
            f"| {r['worst_sigma']:.2f} | {r['after_std_cm']:.2f} |"
        )
    first, last = rows[0], rows[-1]
    grow = last["input_cells"] / first["input_cells"]
    lines += [
        "",
        "wall s: the whole command; merge s: merge.json's `seconds`, the library call (without Python's start-up; its",
        "lazy imports of rasterio, pyproj and laspy fall in read); read .. write: its stages. Station cells: the merged",
        "grid's cells each station contributed to, summed. Worst error / sigma: the largest |estimated - true correction| over every station",
        "and parameter in units of its reported sigma (the common motion of all stations is the prior's: the sigma",
        "includes it).",
        "",
    ]
    if len(rows) > 1:
        co = [r["t"]["coregister"] / r["overlaps"] for r in rows if r["overlaps"]] or [float("nan")]
        fu = [r["t"]["fuse"] / (r["cells"] / 1e6) for r in rows]
        mb = (last["rss_mb"] - first["rss_mb"]) / ((last["input_cells"] - first["input_cells"]) / 1e6)
        lines += [
            f"From {first['n']} to {last['n']} stations the input grows {grow:.0f}x and the merge's own time "
            f"{last['merge_s'] / first['merge_s']:.1f}x ({last['merge_s'] / first['merge_s'] / grow:.2f} of proportional: "
            "read is mostly imports);",
            f"co-registration costs {min(co):.3f}-{max(co):.3f} s per overlap and fusion {min(fu):.2f}-{max(fu):.2f} s per "
            "million merged cells over these sizes;",
            f"the peak memory grows by {mb:.0f} MB per million input cells (with {args.points:,} points a station, read "
            "and written in chunks) over a fixed",
            f"{first['rss_mb']:.0f} MB of interpreter, libraries and one station.",
            "",
        ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
