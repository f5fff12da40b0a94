"""Simulator speed and size: wall time, peak memory and bytes written per preset.

Writes docs/benchmarks/simulate.md. Every row is measured by this run: each preset given is simulated
afresh into a temporary folder (the standard preset takes minutes).

    .venv/bin/python tests/benchmarks/bench_simulate.py                   # tiny and standard
    .venv/bin/python tests/benchmarks/bench_simulate.py --presets tiny    # seconds
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from sites import INSPECT, add_sites_argument
from stamp import header, stamped

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "benchmarks" / "simulate.md"


def measure(preset: str, scene: str = "smooth-slope", seed: int = 0) -> dict:
    """`inspect simulate` of one preset under /usr/bin/time: its JSON, peak RSS and bytes per folder."""
    with tempfile.TemporaryDirectory(dir=ROOT.parent) as d:
        site = Path(d) / "site"
        cmd = ["/usr/bin/time", "-v", INSPECT, "-q", "simulate", str(site), "--scene", scene]
        cmd += ["--preset", preset, "--seed", str(seed), "--json"]
        r = subprocess.run(cmd, capture_output=True, text=True, check=True)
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
        "seed": seed,
        "seconds": res["seconds"],
        "peak_mb": rss_kb / 1024,
        "frames": res["frames"],
        "lidar_points": res["lidar_points"],
        "mb": {k: v / 1e6 for k, v in size.items()},
    }


def write_md(rows: list[dict], out: Path, head: str) -> None:
    scene, seed = rows[0]["scene"], rows[0]["seed"]
    lines = stamped("## Simulator", head) + [
        f"`inspect simulate SITE --preset P` ({scene}, seed {seed}), wall time including calibration captures, peak RSS,",
        "and what it writes. The paper's sweep is 140 stereo frames at 1280x720 over 60 s (the `standard` preset).",
        "Reproduce: `.venv/bin/python tests/benchmarks/bench_simulate.py --presets "
        + " ".join(r["preset"] for r in rows)
        + "`.",
        "",
        "| preset | frames | LiDAR points | seconds | peak MB | survey MB | calibration MB | truth MB |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        mb = r["mb"]
        lines.append(
            f"| {r['preset']} | {r['frames']} | {r['lidar_points']:,} | {r['seconds']:.1f} | {r['peak_mb']:.0f} | "
            f"{mb.get('survey', 0):.1f} | {mb.get('calibration', 0):.1f} | {mb.get('truth', 0):.1f} |"
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=["tiny", "standard"], choices=["tiny", "standard"])
    ap.add_argument("--out", type=Path, default=OUT)
    add_sites_argument(ap)  # no shared sites: each preset is simulated afresh (that is what is measured)
    a = ap.parse_args()
    if a.dry_run:
        print(f"simulate {', '.join(a.presets)} into temporary folders; write {a.out}")
        return 0
    head = header()
    rows = [measure(p) for p in a.presets]
    write_md(rows, a.out, head)
    print(a.out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
