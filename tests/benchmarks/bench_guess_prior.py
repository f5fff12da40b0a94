"""A rig without LiDAR: the design as the survey's prior, with the cut standing 30-50 cm above it (issue 17).

For each scene (seed 0, true rig), the site's own design lowered by CUT (default 0.3 and 0.5 m) is written as a
LandXML and given to `inspect survey --prior`: surveyed as a measurement (`--prior-kind measured`, the old
behaviour: points kept within 0.5 m of the prior) and as a guess (the default for a design: coarse to fine,
survey/guess_prior.py), beside the same survey from the site's LiDAR prior. Errors against truth/asbuilt.tif.

    .venv/bin/python tests/benchmarks/bench_guess_prior.py [--preset tiny|standard] [--scenes ...] [--cuts 0.3 0.5]

Writes docs/benchmarks/guess_prior.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from sites import add_scene_arguments, bench_command, inspect_json, scene_specs
from stamp import header, stamped

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "benchmarks" / "guess_prior.md"
SCENES = ("smooth-slope", "crater-slope", "uneven-slope", "flat")


def _lowered_design(site: Path, cut_m: float, out: Path) -> Path:
    from inspect_cli.design import load_design
    from inspect_cli.landxml import write_landxml

    d = load_design(site / "design" / "design.xml")
    return write_landxml(out, {"lowered": (d.points - [0.0, 0.0, cut_m], d.faces)}, crs=d.crs)


def _survey(site: Path, prior, out: Path, *extra) -> dict:
    rig = site / "truth" / "rig.yaml"
    t = time.perf_counter()
    s, err = inspect_json(
        "survey", site, "--rig", rig, "--prior", prior, "-o", out, "--force", *extra, check=False
    )
    secs = time.perf_counter() - t
    if err:
        return {"error": err, "seconds": secs}
    e, _ = inspect_json("evaluate", out, "--reference", site / "truth" / "asbuilt.tif")
    return {"survey": s, "eval": e, "seconds": secs}


def _cell(r: dict) -> str:
    if "error" in r:
        return "fails: " + r["error"].replace("error: ", "").replace("|", "/")[:70]
    e = r["eval"]
    return f"{e['median_abs_cm']:.2f} / {e['std_cm']:.2f} / {e['mean_cm']:+.2f} / {100 * e['coverage']:.1f}"


def _arguments(ap: argparse.ArgumentParser) -> None:
    add_scene_arguments(ap, SCENES)
    ap.add_argument(
        "--cuts", nargs="+", type=float, default=[0.3, 0.5], help="Cut above the design used as prior, m."
    )
    ap.add_argument("--work", type=Path, default=ROOT.parent / "tmp-bench-guess-prior")


def main() -> None:
    cmd = bench_command(
        __doc__.split("\n\n")[0],
        OUT,
        scene_specs,
        lambda a: f"survey under {a.work}; write {a.out}",
        _arguments,
    )
    if cmd is None:
        return
    args = cmd.args
    head = header()
    sites = cmd.provision()
    rows = []
    for spec, site in sites.items():
        w = args.work / f"{spec.scene}-{args.preset}"
        w.mkdir(parents=True, exist_ok=True)
        inspect_json("prior", site, "--rig", site / "truth" / "rig.yaml", "-o", w / "prior.tif")
        lidar = _survey(site, w / "prior.tif", w / "lidar")
        for cut in args.cuts:
            design = _lowered_design(site, cut, w / f"design-{cut:g}.xml")
            measured = _survey(site, design, w / f"measured-{cut:g}", "--prior-kind", "measured")
            guess = _survey(site, design, w / f"guess-{cut:g}")
            first = (guess.get("survey") or {}).get("prior", {}).get("first_pass", {})
            rows.append((spec.scene, cut, lidar, measured, guess, first))

    lines = stamped("## A design as the prior (no LiDAR; `--prior design.xml`)", head) + [
        f"Measured by `.venv/bin/python tests/benchmarks/bench_guess_prior.py --preset {args.preset}`; seed 0, true rig.",
        "The site's design lowered by the cut is the prior; errors against truth: median |e| / std / mean, cm, and",
        "coverage of the ROI, %. `measured`: the prior taken as a measurement (points kept within 0.5 m of it, the",
        "old behaviour); `guess`: coarse to fine (docs/survey.md); `first pass`: how far it found the ground above",
        "the prior (median, m) and over how many cells. Seconds are the whole `inspect survey` (two passes for a guess).",
        "",
        "| scene | cut m | LiDAR prior | design as measured | design as guess | first pass m / cells | s LiDAR / guess |",
        "|---|---|---|---|---|---|---|",
    ]
    for scene, cut, lidar, measured, guess, first in rows:
        fp = f"{first['offset_median_m']:+.3f} / {first['cells_measured']}" if first else "-"
        lines.append(
            f"| {scene} | {cut:g} | {_cell(lidar)} | {_cell(measured)} | {_cell(guess)} | {fp} | "
            f"{lidar['seconds']:.0f} / {guess['seconds']:.0f} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(args.out.read_text())


if __name__ == "__main__":
    main()
