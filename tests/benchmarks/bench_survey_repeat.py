"""The survey's speed over repeats: the four scenes' multi-view surveys, interleaved, N rounds.

This VM's speed moves within a session (docs/benchmarks/survey.md, host index and steal), so one run of
bench_survey.py is one sample. This script takes ``--rounds`` samples of each scene as the user runs it
(`inspect survey ...`, its own process), records survey.json's s/m2, the whole command's s/m2 and the
hypervisor's steal share during each, and appends one summary table per invocation to
docs/benchmarks/survey_repeat.md, with its time, commit, host index and load, so that runs at different
times accumulate (each table names the run it comes from).

    .venv/bin/python tests/benchmarks/bench_survey_repeat.py --rounds 3

Sites: bench_survey.py's (sites.py, made once and reused); the LiDAR priors are made afresh by
`inspect prior` under WORK/<site> before the rounds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

from bench_survey import ROOT, SCENES, scene_spec, survey_cmd, timed
from host_index import host_index_s
from sites import INSPECT, add_sites_argument, provision_all, sites_root
from stamp import commit, header, now, stamped

TITLE = "## Survey speed over repeats (`bench_survey_repeat.py`)"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--preset", default="standard", choices=["tiny", "standard"], help="Preset of the sites.")
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    ap.add_argument(
        "--work", type=Path, default=None, help="Priors and outputs (default SITES/bench-survey-repeat)."
    )
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks" / "survey_repeat.md")
    add_sites_argument(ap)
    a = ap.parse_args()
    root = sites_root(a.sites)
    work = a.work or root / "bench-survey-repeat"
    specs = {s: scene_spec(s, a.preset) for s in a.scenes}
    if a.dry_run:
        provision_all(specs.values(), root, dry_run=True)
        print(f"append to {a.out}; priors and outputs under {work}")
        return 0
    head = header()
    paths = provision_all(specs.values(), root)
    sites = {s: paths[spec] for s, spec in specs.items()}
    priors = {}
    for s, site in sites.items():
        priors[s] = work / site.name / "prior.tif"
        priors[s].parent.mkdir(parents=True, exist_ok=True)
        rig = site / "truth" / "rig.yaml"
        subprocess.run(
            [INSPECT, "-q", "prior", str(site), "--rig", str(rig), "-o", str(priors[s])], check=True
        )
    index = host_index_s()
    load = os.getloadavg()
    res: dict[str, list[tuple[float, float, float]]] = {s: [] for s in sites}
    t_start = now()
    for _ in range(a.rounds):
        for s, site in sites.items():
            cmd = survey_cmd(site, site / "truth" / "rig.yaml", priors[s], work / site.name / "out-repeat")
            d, wall, _ = timed(cmd)
            res[s].append((d["s_per_m2"], wall / d["area_m2"], d.get("host_steal", 0.0)))
            print(f"{s}: {d['s_per_m2']:.3f} s/m2 (command {wall / d['area_m2']:.3f})", file=sys.stderr)
    L = [
        f"### {t_start}, commit {commit()}, preset {a.preset}, {a.rounds} round{'s' if a.rounds != 1 else ''}, host index {index:.3f} s, "
        f"load {load[0]:.2f}",
        "",
        "| scene | survey s/m2 median | min | max | whole command s/m2 median | steal % median |",
        "|---|---|---|---|---|---|",
    ]
    for s, v in res.items():
        sv, cv, st = ([x[i] for x in v] for i in range(3))
        L.append(
            f"| {s} | {statistics.median(sv):.3f} | {min(sv):.3f} | {max(sv):.3f} | {statistics.median(cv):.3f} | "
            f"{100 * statistics.median(st):.0f} |"
        )
    intro = stamped(TITLE, head) + [
        "Multi-view surveys of the scenes, interleaved, each `inspect survey` its own process. Target: 0.1 s/m2",
        "(survey.json's `s_per_m2`). One table per invocation, newest last; the stamp above is the newest's, and",
        "each table's heading names its own time, commit, host index and 1-minute load average at its start.",
        "",
    ]
    old = a.out.read_text().split("\n### ", 1) if a.out.is_file() else [""]
    body = ("### " + old[1]).rstrip("\n").split("\n") if len(old) > 1 else []
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(intro + body + ([""] if body else []) + L) + "\n")
    print(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
