"""Ingest speed: `inspect export-bag` then `inspect ingest` of the standard preset, in MCAP and ROS 1.

Writes docs/benchmarks/ingest.md. Run: ``.venv/bin/python tests/benchmarks/bench_ingest.py [--preset P] [--sites DIR]``.
The site (smooth-slope, seed 0; standard: 140 stereo frames at 1280x720, 2 x 60 LiDAR revolutions of 64 x 1024)
comes from tests/benchmarks/sites.py (made once, reused).
Each ingest runs once as its own process; wall and CPU seconds are both given, with the host index and the
hypervisor's steal share beside them (the machine is shared), and the ingested survey is checked to be the
original's (frames.csv byte for byte, scans' joint readings equal).
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from host_index import cpu_times, host_index_s, steal_fraction  # noqa: E402
from sites import SiteSpec, bench_command  # noqa: E402
from stamp import header, stamped  # noqa: E402

OUT = ROOT / "docs" / "benchmarks" / "ingest.md"


def _inspect(*args) -> tuple[dict, float, float]:
    """Run `inspect ... --json`; its JSON, wall seconds and CPU seconds (the child's)."""
    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    w0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-m", "inspect_cli.cli.main", "-q", *map(str, args), "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    wall = time.perf_counter() - w0
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise SystemExit(f"inspect {' '.join(map(str, args))} failed:\n{r.stderr}")
    return json.loads(r.stdout), wall, (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)


def _same_survey(a: Path, b: Path) -> bool:
    from inspect_cli.io.tables import read_scans

    if (a / "survey" / "frames.csv").read_text() != (b / "survey" / "frames.csv").read_text():
        return False
    sa, sb = (
        read_scans(a / "survey" / "lidar" / "scans.csv"),
        read_scans(b / "survey" / "lidar" / "scans.csv"),
    )
    cols = ("swing_deg", "boom_deg", "stick_deg", "bucket_deg")
    return len(sa) == len(sb) and all((sa[c] == sb[c]).all() for c in cols)


def measure(site: Path, fmt: str, tmp: Path) -> dict:
    bag = tmp / ("standard.bag" if fmt == "ros1" else f"standard-{fmt}")
    cfg = tmp / f"{fmt}.yaml"
    ex, ex_wall, _ = _inspect("export-bag", site, "-o", bag, "--format", fmt, "--config-out", cfg, "--force")
    out = tmp / f"site-{fmt}"
    before = cpu_times()
    ing, wall, cpu = _inspect(
        "ingest", bag, "-o", out, "--rig", site / "truth" / "rig.yaml", "--config", cfg, "--force"
    )
    steal = steal_fraction(before, cpu_times())
    row = {
        "format": fmt,
        "bag_mb": ex["mb"],
        "messages": ex["messages"],
        "export_s": ex["seconds"],
        "export_wall_s": ex_wall,
        "ingest_s": ing["seconds"],
        "ingest_wall_s": wall,
        "ingest_cpu_s": cpu,
        "mb_per_s": ing["mb_read"] / ing["seconds"],
        "frames": ing["frames"],
        "scans": ing["scans"],
        "same": _same_survey(site, out),
        "steal": steal,
    }
    shutil.rmtree(out, ignore_errors=True)
    shutil.rmtree(bag, ignore_errors=True) if bag.is_dir() else bag.unlink(missing_ok=True)
    return row


def _arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--preset", default="standard", help="Simulator preset of the site (tiny for a quick run)."
    )


def main() -> None:
    cmd = bench_command(
        __doc__.splitlines()[0],
        OUT,
        lambda a: [SiteSpec("smooth-slope", a.preset, 0)],
        lambda a: f"write {a.out}",
        _arguments,
    )
    if cmd is None:
        return
    args = cmd.args
    head = header(host_index_s())
    site = cmd.provision()[cmd.specs[0]]
    with tempfile.TemporaryDirectory(dir=ROOT.parent, prefix="bench-ingest-") as d:
        rows = [measure(site, fmt, Path(d)) for fmt in ("mcap", "ros1")]
    lines = stamped("## Ingest (`inspect export-bag`, `inspect ingest`)", head) + [
        f"Measured by `.venv/bin/python tests/benchmarks/bench_ingest.py --preset {args.preset}`; single runs.",
        "",
        f"The {args.preset} preset's site ({site.name}) written by `inspect export-bag` as a recorder would (PNG",
        "CompressedImage, PointCloud2, JointState at 50 Hz), then read back by `inspect ingest` with the config",
        "export-bag wrote. `ingest s` is the command's own time (recording open to site written); wall and CPU",
        "are the whole process (imports included). MB/s is the recording's size over `ingest s`. `same survey`:",
        "frames.csv identical byte for byte and the scans' joint readings equal to the original site's.",
        "",
        "| format | recording MB | messages | export s | ingest s | ingest wall s | ingest CPU s | MB/s | frames | scans | same survey | steal |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        steal = f"{100 * r['steal']:.0f} %" if r["steal"] is not None else "-"
        lines.append(
            f"| {r['format']} | {r['bag_mb']:.1f} | {r['messages']:,} | {r['export_s']:.1f} | {r['ingest_s']:.1f} | "
            f"{r['ingest_wall_s']:.1f} | {r['ingest_cpu_s']:.1f} | {r['mb_per_s']:.1f} | {r['frames']} | {r['scans']} | "
            f"{'yes' if r['same'] else 'NO'} | {steal} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(args.out.read_text())


if __name__ == "__main__":
    main()
