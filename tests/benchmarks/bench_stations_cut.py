"""A cut surveyed from three stations placed by GNSS (issue 15): overlap residuals before and after the merge,
the merged accuracy against truth beside the single stations', seconds per station and for the merge, peak memory.

    .venv/bin/python tests/benchmarks/bench_stations_cut.py [--preset standard|tiny] [--stations 3]

The job is simulated once under the sites root (tests/benchmarks/sites.py: `inspect simulate --stations 3
--crs EPSG:3006 --site-origin 674000,6580000,30,37`, smooth-slope, seed 0, stations 8 m apart, the simulator's
GNSS and placement errors), then surveyed as one `inspect survey JOB --rig station-01/truth/rig.yaml`
(each station's prior made on the way from its own scans; `--jobs 1`, so a station's seconds are its own)
under /usr/bin/time, and its stations merged again by `inspect merge` under /usr/bin/time for the merge's
own peak memory. Errors are as-is, in site coordinates, against the job's truth (truth/asbuilt.tif over the
whole cut): what placement and its correction leave, not the shape (`inspect evaluate`'s aligned figures).

Writes docs/benchmarks/stations_cut.md (a standard job: ~5-10 min a station to simulate, minutes to survey).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from sites import ROOT, SiteSpec, add_sites_argument, provision_all, sites_root
from stamp import header, load_note, stamped

OUT = ROOT / "docs" / "benchmarks" / "stations_cut.md"
CRS = "EPSG:3006"
ORIGIN = "674000,6580000,30,37"
INSPECT = [sys.executable, "-m", "inspect_cli.cli.main"]


def job_spec(preset: str, stations: int) -> SiteSpec:
    """The simulated job: ``stations`` stations along a smooth-slope cut, placed in EPSG:3006 by GNSS."""
    opts = (("--stations", str(stations)), ("--crs", CRS), ("--site-origin", ORIGIN))
    return SiteSpec("smooth-slope", preset, 0, opts)


def timed(args: list) -> tuple[float, float, str]:
    """`inspect -q ARGS` under /usr/bin/time: wall seconds, peak RSS (MB) of its largest process, stderr."""
    cmd = ["/usr/bin/time", "-f", "MAXRSS_KB %M", *INSPECT, "-q", *map(str, args)]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"inspect {' '.join(map(str, args))} failed:\n{r.stderr[-3000:]}")
    return wall, int(re.findall(r"MAXRSS_KB (\d+)", r.stderr)[-1]) / 1024, r.stderr


def accuracy(survey_dir: Path, merged_dir: Path, truth: Path) -> dict:
    """As-is error of a station's survey and of the merged DEM over the same cells (the station's)."""
    from inspect_cli.io.dem import Dem, read_dem
    from inspect_cli.survey.evaluate import evaluate

    station = read_dem(survey_dir / "dem.tif")
    merged = read_dem(merged_dir / "dem.tif")
    seen = np.isfinite(station.elevation)
    if "filled" in station.bands:
        seen &= ~(np.nan_to_num(station.bands["filled"]) > 0)
    X, Y = merged.grid.centers()
    row, col, inside = station.grid.index(X, Y)
    mine = inside & seen[row, col]
    z = np.where(mine, merged.elevation, np.nan)
    bands = {"elevation": z} | ({"filled": merged.bands["filled"]} if "filled" in merged.bands else {})
    return {
        "station": evaluate(survey_dir, truth),
        "merged": evaluate(Dem(merged.grid, bands, crs=merged.crs), truth),
    }


def measure(job: Path, work: Path, jobs: int) -> dict:
    out = work / "survey"
    rig = job / "station-01" / "truth" / "rig.yaml"
    wall, rss, _ = timed(["survey", job, "-o", out, "--rig", rig, "--jobs", jobs, "--force"])
    job_json = json.loads((out / "job.json").read_text())
    if job_json["failed"]:
        raise SystemExit(f"stations failed: {job_json['failed']}")
    merge = json.loads((out / "merge.json").read_text())
    names = [s["name"] for s in job_json["stations"]]
    again = work / "merge-again"
    m_wall, m_rss, _ = timed(["merge", *(out / "stations" / n for n in names), "-o", again, "--force"])
    m_again = json.loads((again / "merge.json").read_text())
    from inspect_cli.survey.evaluate import evaluate

    truth = job / "truth" / "asbuilt.tif"
    return {
        "wall_s": wall,
        "rss_mb": rss,
        "job": job_json,
        "merge": merge,
        "merge_again": {"wall_s": m_wall, "rss_mb": m_rss, "seconds": m_again["seconds"]},
        "accuracy": {n: accuracy(out / "stations" / n, out, truth) for n in names},
        "merged": evaluate(out, truth),
    }


def render(out: Path, head: str, a: argparse.Namespace, sim: dict, m: dict) -> str:
    def cm(d: dict | None, key: str, signed: bool = False) -> str:
        v = None if d is None else d.get(key)
        return "-" if v is None else (f"{v:+.2f}" if signed else f"{v:.2f}")

    def err(e: dict) -> str:
        return f"{cm(e, 'median_abs_cm')} / {cm(e, 'std_cm')} / {cm(e, 'mean_cm', True)}"

    merge, jj = m["merge"], m["job"]
    per = {s["name"]: s for s in jj["stations"]}
    ms = {Path(s["survey"]).name: s for s in merge["stations"]}  # merge.json names them "station 1" ...
    note = "" if (a.preset, a.stations, a.jobs) == ("standard", 3, 1) else (
        f" --preset {a.preset} --stations {a.stations} --jobs {a.jobs}"
    )  # fmt: skip
    made = sim.get("made") or {}
    lines = stamped("## A cut from several stations placed by GNSS (`inspect survey JOB`)", head) + [
        f"Measured by `.venv/bin/python tests/benchmarks/bench_stations_cut.py{note}`; a single run. The job: "
        f"{a.stations} {a.preset} stations",
        f"along a smooth-slope cut (seed 0, {CRS}, {sim['simulated'].get('step_m', float('nan')):g} m apart, ROIs "
        f"overlapping {100 * sim['simulated'].get('roi_overlap_fraction', float('nan')):.0f} %), each placed by its "
        "simulated RTK fixes",
        "(the simulator's GNSS noise and bias, its site.yaml placement off by its stated sigma), surveyed with the true rig,",
        "each station's prior made from its own scans on the way, `--jobs "
        f"{a.jobs}`; simulated once under the sites root"
        + (f" ({made['seconds']:.0f} s)" if made.get("seconds") else "")
        + ".",
        "",
        "Errors against the job's truth (truth/asbuilt.tif, the whole cut), as-is in site coordinates: median |e| /",
        "std / mean, cm. `station`: the station's own survey (OUT/stations/NAME); `merged`: the merged DEM over",
        "the same cells. Overlap residual: merge.json's, the station's DEM minus its neighbours' on the shared",
        "cells, median / std, cm, before and after the corrections.",
        "",
        "| station | survey s | prior s | cells | station error | merged error, same cells | overlap m2 "
        "| residual before | residual after | correction dx / dy / dz cm, heading deg | sigma cm, deg | unobserved |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, acc in m["accuracy"].items():
        s, st = per[name], ms[name]
        c, sd = st["correction"], st["correction_sigma"]
        rb, ra = st["residual_before"], st["residual_after"]
        unobs = ", ".join(
            k.removesuffix("_m").removesuffix("_deg") for k, v in st["observed"].items() if not v
        )
        lines.append(
            f"| {name} | {s['survey_seconds']:.0f} | {s['prior_seconds']:.0f} | {acc['station']['count']:,} "
            f"| {err(acc['station'])} | {err(acc['merged'])} | {st['overlap_m2']:.1f} "
            f"| {cm(rb, 'median_cm')} / {cm(rb, 'std_cm')} | {cm(ra, 'median_cm')} / {cm(ra, 'std_cm')} "
            f"| {100 * c['dx_m']:+.2f} / {100 * c['dy_m']:+.2f} / {100 * c['dz_m']:+.2f}, {c['heading_deg']:+.3f} "
            f"| {100 * sd['dx_m']:.2f} / {100 * sd['dy_m']:.2f} / {100 * sd['dz_m']:.2f}, {sd['heading_deg']:.3f} "
            f"| {unobs or '-'} |"
        )
    mg = m["merged"]
    ag = m["merge_again"]
    lines += [
        f"| merged | | | {mg['count']:,} | | {err(mg)} | | | | | | |",
        "",
        f"Seconds: `inspect survey JOB` {m['wall_s']:.0f} s in all (stations one at a time, then the merge); the "
        f"merge inside it {merge['seconds']:.1f} s",
        f"(merge.json: read {merge['timings_s']['read']:.1f}, co-register {merge['timings_s']['coregister']:.1f}, "
        f"fuse {merge['timings_s']['fuse']:.1f}, write {merge['timings_s']['write']:.1f}); the same merge again as "
        f"its own `inspect merge` {ag['wall_s']:.1f} s wall",
        f"({ag['seconds']:.1f} s in the library). Peak memory (/usr/bin/time's maximum resident set, of the "
        f"largest process): the survey {m['rss_mb']:.0f} MB,",
        f"the merge alone {ag['rss_mb']:.0f} MB. Merged DEM: {merge['cells']:,} cells, {merge['shared_cells']:,} "
        f"seen by more than one station; {merge['points']:,} points.",
        "",
    ]
    lines += summary(m) + load_note(head)
    if merge.get("warnings"):
        lines += ["", "merge.json's warnings:", ""] + [f"- {w}" for w in merge["warnings"]]
    lines.append("")
    text = "\n".join(lines)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return text


def summary(m: dict) -> list[str]:
    """What the numbers show, computed from them (either way)."""
    st = [{**s, "name": Path(s["survey"]).name} for s in m["merge"]["stations"]]
    pairs = [
        (s["name"], s["residual_before"]["std_cm"], s["residual_after"]["std_cm"])
        for s in st
        if s["residual_before"]["std_cm"] is not None and s["residual_after"]["std_cm"] is not None
    ]
    out = []
    if pairs:
        worse = [p for p in pairs if p[2] > p[1]]
        med = [
            (s["name"], abs(s["residual_before"]["median_cm"]), abs(s["residual_after"]["median_cm"]))
            for s in st
            if s["residual_before"]["median_cm"] is not None and s["residual_after"]["median_cm"] is not None
        ]
        out.append(
            "Overlaps: the residual std goes "
            + ", ".join(f"{n} {b:.2f} -> {a:.2f}" for n, b, a in pairs)
            + " cm; |median| "
            + ", ".join(f"{n} {b:.2f} -> {a:.2f}" for n, b, a in med)
            + " cm"
            + (
                f"; the corrections make {', '.join(p[0] for p in worse)}'s overlap std worse."
                if worse
                else "; no station's overlap std gets worse."
            )
        )
    rows = [(n, a["station"], a["merged"]) for n, a in m["accuracy"].items()]
    better = [n for n, s, g in rows if g["median_abs_cm"] < s["median_abs_cm"]]
    out.append(
        "Accuracy: the merged DEM's median |e| over a station's cells is "
        + ", ".join(f"{n} {g['median_abs_cm']:.2f} (station {s['median_abs_cm']:.2f})" for n, s, g in rows)
        + f" cm: lower for {len(better)} of {len(rows)} stations"
        + (f" ({', '.join(better)})." if better else ".")
        + f" Over the whole merged DEM {m['merged']['median_abs_cm']:.2f} cm, mean {m['merged']['mean_cm']:+.2f} cm."
    )
    n = sum(s["count"] for _, s, _ in rows)
    common = sum(s["mean_cm"] * s["count"] for _, s, _ in rows) / n
    out.append(
        f"The stations' own mean errors, weighted by their cells, average {common:+.2f} cm beside the merged DEM's "
        f"{m['merged']['mean_cm']:+.2f} cm: the overlaps take out the differences between the stations' placements, "
        "not their common error, which keeps the placements' prior (the merged DEM is as well placed as their mean)."
    )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="standard", choices=("tiny", "standard"))
    ap.add_argument("--stations", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=1, help="`inspect survey --jobs`: stations surveyed at once.")
    ap.add_argument(
        "--work", type=Path, default=None, help="Outputs (default ../tmp-bench-stations-cut-PRESET)."
    )
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument(
        "--render-only",
        action="store_true",
        help="Rewrite --out from --work's measured.json; measure nothing.",
    )
    add_sites_argument(ap)
    a = ap.parse_args()
    spec = job_spec(a.preset, a.stations)
    root = sites_root(a.sites)
    work = a.work or ROOT.parent / f"tmp-bench-stations-cut-{a.preset}"
    if a.dry_run:
        provision_all([spec], root, dry_run=True)
        print(f"survey and merge under {work}; write {a.out}")
        return 0
    saved = work / "measured.json"
    if a.render_only:
        m = json.loads(saved.read_text())
        if "head" in m:
            head, sim = m["head"], m["simulation"]
        else:  # measured by the first version of this script, which kept its stamp in --out only
            head = next(ln for ln in a.out.read_text().splitlines() if ln.startswith("_commit "))
            sim = json.loads((root / f"{spec.name}.provenance.json").read_text())
    else:
        head = header()
        job = provision_all([spec], root)[spec]
        sim = json.loads((root / f"{spec.name}.provenance.json").read_text())
        work.mkdir(parents=True, exist_ok=True)
        m = measure(job, work, a.jobs) | {"head": head, "simulation": sim}
        saved.write_text(json.dumps(m, indent=1, default=str))
    print(render(a.out, head, a, sim, m))
    return 0


if __name__ == "__main__":
    sys.exit(main())
