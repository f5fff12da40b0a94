"""Run the benchmark sections and assemble docs/benchmarks.md from their parts.

Each section is one script, tests/benchmarks/bench_<section>.py, which provisions the simulated sites it
needs (sites.py: made once under the sites root, reused by every later section and run) and writes
docs/benchmarks/<section>.md, stamped with its commit, date and host index. One section reads another's
cache: gauge takes placement's standard sites and calibrated rigs (it runs after it, and refuses, naming the
command, when they are missing); any other can be run alone. On a fresh clone the whole run takes hours
(sites, calibrations, COLMAP, full BA).

    .venv/bin/python tests/benchmarks/run_all.py                       # every section, then assemble
    .venv/bin/python tests/benchmarks/run_all.py --only survey prior   # these sections, then assemble
    .venv/bin/python tests/benchmarks/run_all.py --dry-run             # which sites would be made, what runs
    .venv/bin/python tests/benchmarks/run_all.py --quick               # tiny sites, minutes; writes tmp-bench-quick/
    .venv/bin/python tests/benchmarks/run_all.py --assemble-only

`make benchmark` runs the first form, `make benchmark SECTION=survey` one section.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from sites import ENV_ROOT, sites_root
from stamp import header

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


@dataclass(frozen=True)
class Section:
    """One benchmark section: the script that writes it and how to run it small."""

    name: str
    """The part's file name, docs/benchmarks/<name>.md, and the value of ``--only``."""
    script: str
    """The script in tests/benchmarks/ that measures it and writes the part."""
    quick: tuple[str, ...] = ()
    """Arguments for ``--quick``: tiny sites or small sizes, so that every section runs in minutes."""
    takes_sites: bool = True
    """Whether the script takes ``--sites`` and ``--dry-run`` (sites.py's arguments)."""
    full: tuple[str, ...] = ()
    """Arguments for the full run (without ``--quick``), where the script's defaults are not the section."""


SECTIONS = (
    Section("simulate", "bench_simulate.py", ("--presets", "tiny")),
    Section("calibration", "bench_calibration.py", ("--preset", "tiny", "--seeds", "1")),
    Section("prior", "bench_prior.py", ("--preset", "tiny", "--scenes", "smooth-slope", "flat")),
    Section("ba", "bench_ba.py", ("--dense", "20000"), takes_sites=False),
    Section(
        "survey",
        "bench_survey.py",
        ("--preset", "tiny", "--scenes", "smooth-slope", "--full", "smooth-slope", "--no-robust"),
    ),
    Section(
        "survey_repeat",
        "bench_survey_repeat.py",
        ("--preset", "tiny", "--scenes", "smooth-slope", "--rounds", "1"),
    ),
    Section("colmap", "bench_colmap.py", ("--preset", "tiny", "--runs", "0:12")),
    Section("site_coords", "bench_site_coords.py", ("--preset", "tiny", "--scenes", "smooth-slope")),
    Section("guess_prior", "bench_guess_prior.py", ("--preset", "tiny", "--scenes", "smooth-slope")),
    Section("observability", "bench_observability.py", takes_sites=False),
    # Quick: one tiny scene, one seed; the standard run's calibrations are cached under its --work.
    Section(
        "placement",
        "bench_placement.py",
        ("--preset", "tiny", "--scenes", "smooth-slope", "--seeds", "0"),
        takes_sites=False,
    ),
    # After placement: the standard study takes its cached sites and calibrated rigs (quick: its own tiny site).
    Section("gauge", "bench_gauge.py", ("--preset", "tiny", "--seeds", "2"), takes_sites=False),
    # The issue's own site (uneven-slope seed 91731, where it measured 1.17 deg and 2.28 cm), made in
    # placement's cache by placement's own code when missing.
    Section(
        "gauge_issue_site",
        "bench_gauge.py",
        ("--preset", "tiny", "--seeds", "3"),
        takes_sites=False,
        full=("--scenes", "uneven-slope", "--seeds", "91731", "--provision"),
    ),
    # One survey per site, placed K times by fresh draws of the budget's sources (no re-survey); its sites are
    # simulated without calibration captures under the script's --work.
    Section(
        "budget",
        "bench_budget.py",
        ("--preset", "tiny", "--scenes", "smooth-slope", "--draws", "50"),
        takes_sites=False,
    ),
    Section("ingest", "bench_ingest.py", ("--preset", "tiny")),
    Section("merge", "bench_merge.py", ("--stations", "1", "2"), takes_sites=False),
    Section("stations", "bench_stations.py", ("--stations", "1", "2"), takes_sites=False),
    Section("stations_cut", "bench_stations_cut.py", ("--preset", "tiny")),
    Section(
        "report",
        "bench_report.py",
        (
            "--sizes",
            "500",
        ),
    ),
)
"""In the order of the assembled document (the pipeline's); also the order they run in."""

INTRO = [
    "# Benchmarks",
    "",
    "Measured against the simulator's ground truth and beside the paper's figures. Each section is written by",
    "`tests/benchmarks/bench_<section>.py` and names the commit, date and host (cores, memory, load, and the host",
    "index of tests/benchmarks/host_index.py: seconds of a fixed workload, lower is faster) it was measured on.",
    "`make benchmark` runs them all (hours on a fresh clone: the sites are simulated first, then reused);",
    "`make benchmark SECTION=survey` runs one and reassembles this file. Sites live under "
    f"`${ENV_ROOT}` (default /work/tmp-sites).",
    "Tests never time anything; these scripts do.",
    "",
]


def assemble(parts: Path, out: Path) -> Path:
    """``out`` from the parts in ``parts``: the sections' order first, any other part after them."""
    order = [s.name for s in SECTIONS]
    found = sorted(parts.glob("*.md"), key=lambda p: (order.index(p.stem) if p.stem in order else 99, p.stem))
    text = list(INTRO)
    for p in found:
        text += [p.read_text().rstrip(), ""]
    out.write_text("\n".join(text))
    return out


def ensure_stamp(part: Path, head: str) -> None:
    """Put ``head`` under the part's title when the script wrote none (bench_ba.py does not stamp yet)."""
    lines = part.read_text().split("\n")
    if any(ln.startswith("_commit ") for ln in lines[:6]):
        return
    note = head.rstrip("_") + "; stamped by run_all.py, which ran the script_"
    part.write_text("\n".join([lines[0], "", note, *lines[1:]]))


def command(s: Section, a: argparse.Namespace, parts: Path) -> list[str]:
    cmd = [sys.executable, str(HERE / s.script), "--out", str(parts / f"{s.name}.md")]
    if a.quick:
        cmd += list(s.quick)
        if s.name == "ba":  # its stage results persist between runs: keep the quick ones apart
            cmd += ["--results", str(parts / "ba_results.json")]
    else:
        cmd += list(s.full)
    if s.takes_sites:
        cmd += ["--sites", str(a.sites)]
        if a.dry_run:
            cmd.append("--dry-run")
    return cmd


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", default=None, choices=[s.name for s in SECTIONS], metavar="SECTION",
                    help="Run these sections only: " + ", ".join(s.name for s in SECTIONS) + ".")  # fmt: skip
    ap.add_argument("--assemble-only", action="store_true", help="Only rebuild the document from the parts.")
    ap.add_argument(
        "--dry-run", action="store_true", help="Print each section's command and site plan; run nothing."
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="Tiny sites and small sizes (minutes in all); writes under --out-dir, default tmp-bench-quick/.",
    )
    ap.add_argument(
        "--sites", type=Path, default=None, help=f"Sites root (default ${ENV_ROOT}, else /work/tmp-sites)."
    )
    ap.add_argument(
        "--out-dir",
        type=Path,
        default=None,
        help="Where benchmarks.md and benchmarks/<section>.md go (default docs/, with --quick tmp-bench-quick/).",
    )
    a = ap.parse_args()
    a.sites = sites_root(a.sites)
    out_dir = a.out_dir or (ROOT / "tmp-bench-quick" if a.quick else ROOT / "docs")
    parts = out_dir / "benchmarks"
    failed = []
    if not a.assemble_only:
        if not a.dry_run:
            parts.mkdir(parents=True, exist_ok=True)
        for s in SECTIONS:
            if a.only and s.name not in a.only:
                continue
            cmd = command(s, a, parts)
            print(f"== {s.name}: {' '.join(cmd[1:])}", flush=True)
            if a.dry_run and not s.takes_sites:
                continue
            head = header() if not a.dry_run else ""
            r = subprocess.run(cmd, cwd=ROOT)
            if r.returncode != 0:
                print(f"{s.script} failed with exit code {r.returncode}", file=sys.stderr)
                failed.append(s.name)
            elif not a.dry_run:
                ensure_stamp(parts / f"{s.name}.md", head)
    if a.dry_run:
        return 0
    print(assemble(parts, out_dir / "benchmarks.md"))
    if failed:
        print(f"failed sections (their parts are the previous ones): {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
