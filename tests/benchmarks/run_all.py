"""Run every benchmark (tests/benchmarks/bench_*.py) and assemble docs/benchmarks.md from their tables.

Usage: .venv/bin/python tests/benchmarks/run_all.py [--only NAME ...] [--assemble-only]
Each bench_<topic>.py writes docs/benchmarks/<topic>.md; this script concatenates them in pipeline order.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
PARTS = ROOT / "docs" / "benchmarks"
ORDER = ["simulate", "calibration", "prior", "ba", "survey", "survey_repeat", "colmap", "report"]


def assemble() -> Path:
    parts = sorted(PARTS.glob("*.md"), key=lambda p: (ORDER.index(p.stem) if p.stem in ORDER else 99, p.stem))
    text = [
        "# Benchmarks",
        "",
        "Measured on this project's machine kind (2 cores, 24 GB, no GPU) against the simulator's ground truth and",
        "beside the paper's figures. Each section is written by `tests/benchmarks/bench_<topic>.py`; re-run one with",
        "`.venv/bin/python tests/benchmarks/bench_<topic>.py`, all with `make benchmark`. Tests never time anything;",
        "these scripts do.",
        "",
    ]
    for p in parts:
        text += [p.read_text().rstrip(), ""]
    out = ROOT / "docs" / "benchmarks.md"
    out.write_text("\n".join(text) + "\n")
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--assemble-only", action="store_true")
    a = ap.parse_args()
    if not a.assemble_only:
        for script in sorted(HERE.glob("bench_*.py")):
            topic = script.stem[len("bench_") :]
            if a.only and topic not in a.only:
                continue
            print(f"== {script.name}", flush=True)
            r = subprocess.run([sys.executable, str(script)], cwd=ROOT)
            if r.returncode != 0:
                print(f"{script.name} failed with exit code {r.returncode}", file=sys.stderr)
                return r.returncode
    print(assemble())
    return 0


if __name__ == "__main__":
    sys.exit(main())
