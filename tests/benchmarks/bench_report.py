"""Report stage: accuracy of the deviation against simulator truth, and speed / memory by grid size.

Writes docs/benchmarks/report.md. Run: .venv/bin/python tests/benchmarks/bench_report.py [--sizes 500 1000 2000]
(about two minutes: three tiny simulated sites, made once under the sites root by sites.py and reused, then
`inspect report` on synthetic grids up to 4 M cells).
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
from sites import INSPECT, SiteSpec, bench_command
from stamp import header, stamped

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "benchmarks" / "report.md"
SCENES = ("smooth-slope", "crater-slope", "cut-45")
TIN_VERTICES = 60
"""The synthetic design of the speed runs: a TIN of TIN_VERTICES x TIN_VERTICES vertices."""


def accuracy(scene: str, site: Path, tmp: Path) -> dict:
    """truth/asbuilt.tif against design/design.xml; reference = truth asbuilt - truth design.tif (analytic design)."""
    from inspect_cli.io.dem import read_dem
    from inspect_cli.report import ReportConfig, run

    t0 = time.perf_counter()
    res = run(
        site / "truth" / "asbuilt.tif",
        site / "design" / "design.xml",
        tmp / f"rep-{scene}",
        ReportConfig(),
        force=True,
    )
    secs = time.perf_counter() - t0
    asb, des = read_dem(site / "truth" / "asbuilt.tif"), read_dem(site / "truth" / "design.tif")
    dev = read_dem(tmp / f"rep-{scene}" / "deviation.tif").bands["deviation"]
    m = np.isfinite(dev)
    truth = (asb.elevation - des.elevation)[m]
    e = dev[m] - truth
    a = asb.grid.cell_m**2
    v = res.summary["volumes"]
    return {
        "scene": scene,
        "cells": int(m.sum()),
        "err_max_mm": 1000 * float(np.abs(e).max()),
        "err_rms_mm": 1000 * float(np.sqrt(np.mean(e**2))),
        "bias_mm": 1000 * res.summary["statistics"]["mean_m"],
        "truth_bias_mm": 1000 * float(truth.mean()),
        "cut_m3": v["cut_m3"],
        "truth_cut_m3": float(np.clip(truth, 0, None).sum() * a),
        "fill_m3": v["fill_m3"],
        "truth_fill_m3": float(np.clip(-truth, 0, None).sum() * a),
        "verdict": res.verdict,
        "hotspots": res.summary["hotspots"]["count"],
        "seconds": secs,
    }


def speed(n: int, tmp: Path) -> dict:
    """`inspect report` on an n x n DEM (2 cm cells) against a TIN_VERTICES^2-vertex TIN, in a fresh process."""
    from inspect_cli.io.dem import Dem, Grid, write_dem
    from inspect_cli.landxml import write_landxml

    g = Grid(0.0, 0.0, 0.02, n, n)
    xc, yc = g.centers()
    L = n * 0.02
    rng = np.random.default_rng(0)
    z = 0.1 * xc + 0.02 * np.sin(xc) + rng.normal(0, 0.005, g.shape)
    z += 0.08 * np.exp(-((xc - L / 3) ** 2 + (yc - L / 2) ** 2) / (0.02 * L**2))
    write_dem(
        tmp / f"s{n}" / "dem.tif",
        Dem(g, {"elevation": z, "sigma": np.full(g.shape, 0.005), "count": np.ones(g.shape)}),
    )
    k = TIN_VERTICES
    xs, ys = np.meshgrid(np.linspace(0, L, k), np.linspace(0, L, k))
    pts = np.column_stack([xs.ravel(), ys.ravel(), 0.1 * xs.ravel()])
    i = np.arange(k * k).reshape(k, k)
    q = [i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()]
    faces = np.concatenate([np.column_stack([q[0], q[1], q[3]]), np.column_stack([q[0], q[3], q[2]])])
    write_landxml(tmp / f"d{n}.xml", {"d": (pts, faces)})
    cmd = ["/usr/bin/time", "-v", INSPECT, "-q", "report", str(tmp / f"s{n}"), "--design", str(tmp / f"d{n}.xml"),
           "-o", str(tmp / f"r{n}"), "--force", "--json"]  # fmt: skip
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr).group(1)) / 1024
    summ = json.loads((tmp / f"r{n}" / "summary.json").read_text())
    return {"cells": n * n, "wall_s": wall, "rss_mb": rss, "timings": summ["provenance"]["timings_s"],
            "html_kb": (tmp / f"r{n}" / "report.html").stat().st_size / 1024, "faces": len(faces)}  # fmt: skip


def _arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--sizes", type=int, nargs="+", default=[500, 1000, 2000], help="DEM edges (cells) to time."
    )


def main() -> int:
    cmd = bench_command(
        __doc__.split("\n\n")[0],
        OUT,
        lambda a: [SiteSpec(s, "tiny", 0) for s in SCENES],
        lambda a: f"write {a.out}",
        _arguments,
    )
    if cmd is None:
        return 0
    args = cmd.args
    head = header()
    sites = cmd.provision()
    with tempfile.TemporaryDirectory(dir=ROOT.parent) as d:
        tmp = Path(d)
        acc = [accuracy(spec.scene, site, tmp) for spec, site in sites.items()]
        spd = [speed(n, tmp) for n in args.sizes]
    worst = max(acc, key=lambda r: r["err_max_mm"])
    sizes = "" if args.sizes == [500, 1000, 2000] else " --sizes " + " ".join(map(str, args.sizes))
    lines = stamped("## Report (`inspect report`)", head) + [
        f"Measured by `.venv/bin/python tests/benchmarks/bench_report.py{sizes}`; single runs.",
        "",
        "### Deviation against simulator truth (tiny preset, seed 0, truth/asbuilt.tif vs design/design.xml)",
        "",
        "Reference: truth/asbuilt.tif minus truth/design.tif (the analytic design) on the same cells. Since the",
        "as-built cancels, the error is exactly analytic design minus the simulator's LandXML TIN as we sample it:",
        "the TIN's linearisation (a coarser grid of the analytic design; on cut-45 it cuts the sharp bends of the",
        f"45-degree face and side walls; the largest error, {worst['err_max_mm']:.0f} mm, is on {worst['scene']}) plus our "
        "sampling, which the closed-form tests show exact",
        "to float precision. Volumes differ from truth by the same linearisation.",
        "",
        "| scene | cells | max err mm | RMS err mm | bias mm (truth) | cut m3 (truth) | over-cut m3 (truth) | verdict | hotspots | s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for a in acc:
        lines.append(
            f"| {a['scene']} | {a['cells']} | {a['err_max_mm']:.2f} | {a['err_rms_mm']:.2f} | {a['bias_mm']:.2f} ({a['truth_bias_mm']:.2f}) "
            f"| {a['cut_m3']:.3f} ({a['truth_cut_m3']:.3f}) | {a['fill_m3']:.3f} ({a['truth_fill_m3']:.3f}) | {a['verdict']} | {a['hotspots']} | {a['seconds']:.1f} |"
        )
    lines += [
        "",
        f"### Speed and memory by DEM size (2 cm cells, {spd[0]['faces']:,}-face TIN design, sigma band, whole "
        "`inspect report` process)",
        "",
        "| cells | wall s | peak RSS MB | read | deviation + stats | hotspots + sections | figures | write | report.html KB |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in spd:
        t = s["timings"]
        lines.append(
            f"| {s['cells']:,} | {s['wall_s']:.1f} | {s['rss_mb']:.0f} | {t['read inputs']:.2f} | {t['deviation and statistics']:.2f} "
            f"| {t['hotspots and sections']:.2f} | {t['figures']:.2f} | {t['write files']:.2f} | {s['html_kb']:.0f} |"
        )
    lines.append("")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
