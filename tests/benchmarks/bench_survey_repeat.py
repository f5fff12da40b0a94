"""The survey's speed over repeats: the four standard scenes' multi-view surveys, interleaved, N rounds.

This VM's speed moves within a session (docs/benchmarks/survey.md, host index and steal), so one run of
bench_survey.py is one sample. This script takes ``--rounds`` samples of each scene as the user runs it
(`inspect survey ...`, its own process), records survey.json's s/m2, the whole command's s/m2 and the
hypervisor's steal share during each, and appends one summary table per invocation to
docs/benchmarks/survey_repeat.md, with the time and commit, so that runs at different times accumulate.

    .venv/bin/python tests/benchmarks/bench_survey_repeat.py --rounds 3

Sites and priors as bench_survey.py leaves them (/work/tmp-sites, /work/tmp-sites/bench-survey/<scene>/prior.tif).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bench_survey import ROOT, SCENES, _site, _timed, survey_cmd
from host_index import host_index_s


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--sites", type=Path, default=Path("/work/tmp-sites"))
    ap.add_argument("--work", type=Path, default=Path("/work/tmp-sites/bench-survey"))
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks" / "survey_repeat.md")
    a = ap.parse_args()
    sites = {s: _site(a.sites, s) for s in SCENES}
    for s in SCENES:
        if not (a.work / s / "prior.tif").is_file():
            sys.exit(f"{a.work / s / 'prior.tif'} missing: run bench_survey.py first")
    index = host_index_s()
    res: dict[str, list[tuple[float, float, float]]] = {s: [] for s in SCENES}
    t_start = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    for _ in range(a.rounds):
        for s, site in sites.items():
            cmd = survey_cmd(
                site, site / "truth" / "rig.yaml", a.work / s / "prior.tif", a.work / s / "out-repeat"
            )
            d, wall, _ = _timed(cmd)
            res[s].append((d["s_per_m2"], wall / d["area_m2"], d.get("host_steal", 0.0)))
            print(f"{s}: {d['s_per_m2']:.3f} s/m2 (command {wall / d['area_m2']:.3f})", file=sys.stderr)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    L = [
        f"### {t_start}, commit {commit.stdout.strip() or '?'}, {a.rounds} rounds, host index {index:.3f} s",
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
    head = [
        "## Survey speed over repeats (`bench_survey_repeat.py`)",
        "",
        "Multi-view surveys of the four standard scenes, interleaved, each `inspect survey` its own process; other",
        "jobs on the machine paused. Target: 0.1 s/m2 (survey.json's `s_per_m2`). One table per invocation, newest last.",
        "",
    ]
    old = a.out.read_text().split("\n### ", 1) if a.out.is_file() else [""]
    body = ("### " + old[1]).rstrip("\n").split("\n") if len(old) > 1 else []
    a.out.write_text("\n".join(head + body + ([""] if body else []) + L) + "\n")
    print(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
