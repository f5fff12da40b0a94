"""Scaling of `inspect survey JOB` by number of stations: survey + merge, on the local pool and on Dask.

Writes docs/benchmarks/stations.md. Run (Dask distributed installed: the `cluster` extra):
.venv/bin/python tests/benchmarks/bench_stations.py [--stations 1 2 4 8] [--preset tiny] [--workers 2]

One job of the largest count is simulated (`inspect simulate --stations`, smooth-slope, seed 0, EPSG:3006,
8 m between stations) and each station's prior made from its scans once; a job of N stations is its first N
(a job folder listing them, the station folders linked). Each count is then surveyed and merged twice with
the same priors (`--prior-dir`), the true rig and `--threads 1` per station, as its own `inspect survey JOB`
process:

- locally: the process pool, `--jobs W`;
- on Dask: `--scheduler` of a `distributed.LocalCluster` of W worker processes with one thread each,
  started by this script (so its workers are this script's children, on this machine).

Wall time is the command's; peak memory is the largest sum of the resident memory of the command's
process tree (and of the cluster's worker processes, for Dask), sampled every 50 ms with psutil (the
workers' idle memory is in it). The merge's own seconds and cells come from merge.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil
import yaml

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from stamp import header, load_note, stamped  # noqa: E402

OUT = ROOT / "docs" / "benchmarks" / "stations.md"
INSPECT = [sys.executable, "-m", "inspect_cli.cli.main"]
CRS = "EPSG:3006"
ORIGIN = (674_000.0, 6_580_000.0, 100.0, 30.0)
STEP_M = 8.0


def sub_job(full: Path, root: Path, n: int) -> Path:
    """A job folder of ``full``'s first ``n`` stations: site.yaml trimmed, everything else linked."""
    root.mkdir(parents=True)
    meta = yaml.safe_load((full / "site.yaml").read_text())
    meta["stations"] = meta["stations"][:n]
    for p in full.iterdir():
        if p.name != "site.yaml" and (not p.name.startswith("station-") or p.name in meta["stations"]):
            (root / p.name).symlink_to(p)
    (root / "site.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return root


class PeakRss:
    """The largest total resident memory of some processes and their children, sampled in a thread."""

    def __init__(self, roots: list[psutil.Process]):
        self.roots, self.peak, self._stop = roots, 0, threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def _total(self) -> int:
        seen, total = set(), 0
        for r in self.roots:
            try:
                procs = [r, *r.children(recursive=True)]
            except psutil.NoSuchProcess:
                continue
            for p in procs:
                if p.pid in seen:
                    continue
                seen.add(p.pid)
                try:
                    total += p.memory_info().rss
                except psutil.NoSuchProcess:
                    pass
        return total

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self._total())
            time.sleep(0.05)

    def __enter__(self) -> PeakRss:
        self._t.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join()


def survey(
    job: Path, out: Path, rig: Path, priors: Path, workers: int, scheduler=None, cluster_pids=()
) -> dict:
    cmd = [*INSPECT, "-q", "survey", str(job), "-o", str(out), "--rig", str(rig), "--prior-dir", str(priors)]
    cmd += ["--threads", "1", "--jobs", str(workers)]
    if scheduler:
        cmd += ["--scheduler", scheduler]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    roots = [psutil.Process(proc.pid), *(psutil.Process(p) for p in cluster_pids)]
    with PeakRss(roots) as rss:
        _, err = proc.communicate()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"inspect survey failed:\n{err}")
    job_json = json.loads((out / "job.json").read_text())
    merge = json.loads((out / "merge.json").read_text())
    if job_json["failed"]:
        raise SystemExit(f"stations failed: {job_json['failed']}")
    return {
        "wall_s": wall,
        "rss_mb": rss.peak / 2**20,
        "station_s": [s["survey_seconds"] for s in job_json["stations"]],
        "merge_s": merge["seconds"],
        "cells": merge["cells"],
        "shared": merge["shared_cells"],
        "merge_t": merge["timings_s"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stations", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--workers", type=int, default=2, help="Local pool size and Dask worker processes.")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument(
        "--render-only",
        action="store_true",
        help="Rewrite the table from the measurements saved beside --out (its .json), running nothing.",
    )
    args = ap.parse_args()
    saved = args.out.with_suffix(".json")
    if args.render_only:
        m = json.loads(saved.read_text())
        return render(args.out, m["head"], m["args"], m["sim_s"], m["prior_s"], m["rows"])
    from distributed import LocalCluster

    from inspect_cli.prior import run as prior_run
    from inspect_cli.rig import load_rig
    from inspect_cli.simulate.config import config_for, georef_for
    from inspect_cli.simulate.stations import simulate_job

    head = header()
    n_max = max(args.stations)
    rows = []
    with tempfile.TemporaryDirectory(dir=ROOT.parent, prefix="tmp-bench-stations-") as d:
        tmp = Path(d)
        t = time.perf_counter()
        full = tmp / "job"
        cfg = config_for("smooth-slope", args.preset, 0)
        simulate_job(full, cfg, n_max, georef_for(CRS, ORIGIN), step_m=STEP_M)
        sim_s = time.perf_counter() - t
        rig = full / "station-01" / "truth" / "rig.yaml"
        priors = tmp / "priors"
        priors.mkdir()
        t = time.perf_counter()
        names = yaml.safe_load((full / "site.yaml").read_text())["stations"]
        for name in names:
            prior_run(full / name, load_rig(rig), out_path=priors / f"{name}.tif")
        prior_s = (time.perf_counter() - t) / len(names)
        with LocalCluster(
            n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster:
            pids = [w.pid for w in cluster.workers.values()]
            for n in args.stations:
                job = sub_job(full, tmp / f"n{n}", n)
                local = survey(job, tmp / f"n{n}-local", rig, priors, args.workers)
                dask = survey(
                    job, tmp / f"n{n}-dask", rig, priors, args.workers, cluster.scheduler_address, pids
                )
                rows.append({"n": n, "local": local, "dask": dask})
                print(n, {k: v for k, v in local.items() if k != "merge_t"}, flush=True)
                print(n, {k: v for k, v in dask.items() if k != "merge_t"}, flush=True)
    run_args = {"stations": args.stations, "preset": args.preset, "workers": args.workers}
    saved.parent.mkdir(parents=True, exist_ok=True)
    saved.write_text(
        json.dumps(
            {"head": head, "args": run_args, "sim_s": sim_s, "prior_s": prior_s, "rows": rows}, indent=1
        )
    )
    return render(args.out, head, run_args, sim_s, prior_s, rows)


def render(out: Path, head: str, a: dict, sim_s: float, prior_s: float, rows: list[dict]) -> int:
    """docs/benchmarks/stations.md from the measurements."""
    args = argparse.Namespace(out=out, **a)
    default = (args.stations, args.preset, args.workers) == ([1, 2, 4, 8], "tiny", 2)
    note = "" if default else (
        " --stations " + " ".join(map(str, args.stations)) + f" --preset {args.preset} --workers {args.workers}"
    )  # fmt: skip
    lines = stamped("## Several stations: survey + merge by number of stations", head) + [
        f"Measured by `.venv/bin/python tests/benchmarks/bench_stations.py{note}`; single runs. One {args.preset} job",
        f"(smooth-slope, seed 0, {CRS}, stations {STEP_M:g} m apart; simulated in {sim_s:.1f} s), each station's prior",
        f"made once ({prior_s:.1f} s a station, not in the table); a job of N stations is its first N. Each row is",
        "`inspect survey JOB --prior-dir --rig --threads 1` as its own process: locally with the process pool",
        f"(`--jobs {args.workers}`), and on a `distributed.LocalCluster` of {args.workers} worker processes with one thread each",
        "(`--scheduler`; the same machine, so it measures Dask's overhead, not a cluster's reach).",
        "",
        "| stations | local wall s | local peak MB | Dask wall s | Dask peak MB | survey s per station (local / Dask) "
        "| merged cells | shared cells | merge s (local) | merge s per M cells | fuse s per M cells |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lo, da = r["local"], r["dask"]
        per_lo = sum(lo["station_s"]) / len(lo["station_s"])
        per_da = sum(da["station_s"]) / len(da["station_s"])
        lines.append(
            f"| {r['n']} | {lo['wall_s']:.1f} | {lo['rss_mb']:.0f} | {da['wall_s']:.1f} | {da['rss_mb']:.0f} "
            f"| {per_lo:.1f} / {per_da:.1f} | {lo['cells']:,} | {lo['shared']:,} | {lo['merge_s']:.2f} "
            f"| {lo['merge_s'] / (lo['cells'] / 1e6):.2f} | {lo['merge_t']['fuse'] / (lo['cells'] / 1e6):.2f} |"
        )
    lines += [
        "",
        "Wall s: the whole command (Python's start-up, the stations, the merge, writing OUT). Peak MB: the largest",
        "total resident memory of the command's processes (its pool's workers included) and, for Dask, of the",
        "cluster's worker processes (their idle interpreters included), sampled every 50 ms. Survey s per station:",
        "job.json's `survey_seconds`, averaged. Merge s: merge.json's `seconds` (the library call); per M cells: over",
        "the merged DEM's cells with data.",
        "",
    ]
    if len(rows) > 1:
        a, b = rows[0]["local"], rows[-1]["local"]
        lines += [
            f"From {rows[0]['n']} to {rows[-1]['n']} stations the merged cells grow {b['cells'] / a['cells']:.1f}x, the local "
            f"wall time {b['wall_s'] / a['wall_s']:.1f}x, on Dask {rows[-1]['dask']['wall_s'] / rows[0]['dask']['wall_s']:.1f}x."
        ]
        multi = [r for r in rows if r["local"]["shared"]]
        if len(multi) > 1:
            lines += merge_growth(multi)
        note = load_note(head)
        lines += [note[0].removesuffix(".") + " (compare the two runs of each merge above)."] if note else []
        lines.append("")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


def merge_growth(multi: list[dict]) -> list[str]:
    """What the rows with an overlap show of the merge's cost against the cells, either way.

    Every row merges twice (after the local run and after the Dask run: the same merge, in the command's
    process): their two growth figures are a measure of the noise."""
    first, last = multi[0], multi[-1]
    cells = last["local"]["cells"] / first["local"]["cells"]
    shared = last["local"]["shared"] / first["local"]["shared"]

    def growth(stage: str) -> list[float]:
        return [last[k]["merge_t"][stage] / first[k]["merge_t"][stage] for k in ("local", "dask")]

    def work(x: dict) -> float:  # the merge without reading (mostly imports)
        t = x["merge_t"]
        return t["coregister"] + t["fuse"] + t["write"]

    w = [work(last[k]) / work(first[k]) for k in ("local", "dask")]
    fuse, co = growth("fuse"), growth("coregister")

    def verdict(g: list[float], base: float, what: str) -> str:
        lo, hi = min(g), max(g)
        if hi <= base:
            return f"no faster than the {what}"
        if lo > base:
            return f"faster than the {what} (up to {hi / base:.2f}x their growth)"
        return f"about as fast as the {what}: one run below their growth, one above ({lo / base:.2f}-{hi / base:.2f}x it)"

    def pair(g: list[float]) -> str:
        return f"{g[0]:.1f}x / {g[1]:.1f}x"

    return [
        f"From {first['n']} stations (the first with an overlap to co-register) to {last['n']} the merged cells grow "
        f"{cells:.1f}x and the shared cells {shared:.1f}x. The same merge ran twice per row (after the local and after "
        "the Dask run; local / Dask): co-register, fuse and write grow "
        f"{pair(w)}, {verdict(w, cells, 'cells')}; fusion alone {pair(fuse)}, {verdict(fuse, cells, 'cells')}; "
        f"co-registration {pair(co)}, {verdict(co, shared, 'shared cells')} (it works on the overlaps). "
        "bench_merge.py's synthetic stations measure the merge alone on larger inputs."
    ]


if __name__ == "__main__":
    sys.exit(main())
