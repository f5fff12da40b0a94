"""Simulator speed and size: wall time, peak memory and bytes written per preset.

Writes docs/benchmarks/simulate.md. Run: .venv/bin/python tests/benchmarks/bench_simulate.py [--standard]
(the standard preset takes minutes; without --standard only tiny is measured and the last standard
figures in the file are kept).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "benchmarks" / "simulate.md"
INSPECT = str(Path(sys.executable).parent / "inspect")


def measure(preset: str, scene: str = "smooth-slope") -> dict:
    with tempfile.TemporaryDirectory(dir=ROOT.parent) as d:
        site = Path(d) / "site"
        r = subprocess.run(
            [
                "/usr/bin/time",
                "-v",
                INSPECT,
                "-q",
                "simulate",
                str(site),
                "--scene",
                scene,
                "--preset",
                preset,
                "--json",
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        res = json.loads(r.stdout)
        rss_kb = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr).group(1))
        size = {
            p.name: sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
            for p in site.iterdir()
            if p.is_dir()
        }
    return {
        "preset": preset,
        "scene": scene,
        "seconds": res["seconds"],
        "peak_mb": rss_kb / 1024,
        "frames": res["frames"],
        "lidar_points": res["lidar_points"],
        "mb": {k: v / 1e6 for k, v in size.items()},
    }


def main() -> None:
    rows = [measure("tiny")]
    if "--standard" in sys.argv:
        rows.append(measure("standard"))
    elif OUT.is_file():
        keep = [ln for ln in OUT.read_text().splitlines() if ln.startswith("| standard")]
        rows += [ln for ln in keep]
    lines = [
        "## Simulator",
        "",
        "`inspect simulate SITE --preset P` (smooth-slope, seed 0), wall time including calibration captures, peak RSS,",
        "and what it writes. The paper's sweep is 140 stereo frames at 1280x720 over 60 s (the `standard` preset).",
        "",
        "| preset | frames | LiDAR points | seconds | peak MB | survey MB | calibration MB | truth MB |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if isinstance(r, str):
            lines.append(r)
            continue
        mb = r["mb"]
        lines.append(
            f"| {r['preset']} | {r['frames']} | {r['lidar_points']:,} | {r['seconds']:.1f} | {r['peak_mb']:.0f} | "
            f"{mb.get('survey', 0):.1f} | {mb.get('calibration', 0):.1f} | {mb.get('truth', 0):.1f} |"
        )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print(OUT.read_text())


if __name__ == "__main__":
    main()
