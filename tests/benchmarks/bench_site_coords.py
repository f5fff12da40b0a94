"""One station in site coordinates (issue 14): the survey in a national grid against the same survey in the
vehicle frame, and placed by the machine's GNSS against what the GNSS's stated sigmas predict.

For each scene (seed 0, true rig standing in for a calibrated one):

- vehicle: the plain site (tests/benchmarks/sites.py), prior + survey + evaluate against truth/asbuilt.tif;
- site, exact: the same seed simulated with ``--crs EPSG:3006 --site-origin 674000,6580000,30,37
  --placement-error 0`` and gnss.csv left out (site.yaml's exact placement), surveyed and evaluated against
  its truth in the CRS: the issue's "equal within 0.05 cm and 0.5 percentage points";
- site, GNSS: the same with the simulator's RTK noise and bias and gnss.csv (the survey fits the placement),
  beside the placement's stated vertical sigma and the as-is error it predicts.

    .venv/bin/python tests/benchmarks/bench_site_coords.py [--preset tiny|standard] [--scenes ...]

Writes docs/benchmarks/site_coords.md. The georeferenced sites are simulated under --work (minutes each
at the standard preset).
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from sites import add_scene_arguments, bench_command, inspect_json, scene_specs
from stamp import header, stamped

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "benchmarks" / "site_coords.md"
SCENES = ("smooth-slope", "crater-slope", "uneven-slope", "flat")
ORIGIN = "674000,6580000,30,37"


def _inspect(*args) -> dict:
    return inspect_json(*args)[0]


def _run(site: Path, work: Path) -> dict:
    """prior, survey and evaluate of ``site`` with its true rig into ``work``."""
    rig = site / "truth" / "rig.yaml"
    work.mkdir(parents=True, exist_ok=True)
    _inspect("prior", site, "--rig", rig, "-o", work / "prior.tif")
    s = _inspect(
        "survey", site, "--rig", rig, "--prior", work / "prior.tif", "-o", work / "survey", "--force"
    )
    e = _inspect("evaluate", work / "survey", "--reference", site / "truth" / "asbuilt.tif")
    # The report against the site's own design (vehicle frame or CRS), default tolerances: what a site
    # engineer reads; the "within 0.5 percentage points" is on its shares.
    r = _inspect(
        "report",
        work / "survey",
        "--design",
        site / "design" / "design.xml",
        "-o",
        work / "report",
        "--force",
    )
    return {"survey": s, "eval": e, "report": r}


def _arguments(ap: argparse.ArgumentParser) -> None:
    add_scene_arguments(ap, SCENES)
    ap.add_argument("--work", type=Path, default=ROOT.parent / "tmp-bench-site-coords")


def main() -> None:
    cmd = bench_command(
        __doc__.split("\n\n")[0],
        OUT,
        scene_specs,
        lambda a: f"simulate georeferenced sites under {a.work}; write {a.out}",
        _arguments,
    )
    if cmd is None:
        return
    args = cmd.args
    head = header()
    sites = cmd.provision()
    rows = []
    for spec, vsite in sites.items():
        w = args.work / f"{spec.scene}-{args.preset}"
        exact, gnss = w / "site-exact", w / "site-gnss"
        for path, err in ((exact, "0"), (gnss, "1")):
            if not (path / "site.yaml").is_file():
                _inspect(
                    "simulate", path, "--scene", spec.scene, "--preset", args.preset, "--seed", "0",
                    "--crs", "EPSG:3006", "--site-origin", ORIGIN, "--placement-error", err, "--force",
                )  # fmt: skip
        # Placed by site.yaml's exact matrix: without gnss.csv (which would also correct the encoder's mean).
        (exact / "survey" / "gnss.csv").unlink(missing_ok=True)
        v = _run(vsite, w / "vehicle")
        x = _run(exact, w / "exact")
        g = _run(gnss, w / "gnss")
        rows.append((spec.scene, v, x, g))
        shutil.rmtree(w / "vehicle" / "survey", ignore_errors=True)

    def cov(r):  # the survey's area, m2
        return r["survey"]["area_m2"]

    lines = stamped("## Site coordinates (`--crs`, one station)", head) + [
        f"Measured by `.venv/bin/python tests/benchmarks/bench_site_coords.py --preset {args.preset}`; seed 0,",
        "true rig. Errors against each site's truth (in the vehicle frame, or in EPSG:3006 resampled from it),",
        "median |e| / std, cm. `exact`: the site placed by site.yaml's exact T_site_vehicle (gnss.csv left out);",
        "`GNSS`: placed by the simulated RTK fixes (1 / 2 cm and 0.05 deg white, 1 / 1.5 cm and 0.05 deg bias).",
        "",
        "| scene | vehicle | site, exact | difference | area vehicle / exact m2 | GNSS as-is | GNSS mean | stated vertical sigma |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for scene, v, x, g in rows:
        ev, ex, eg = v["eval"], x["eval"], g["eval"]
        pl = g["survey"].get("placement") or {}
        sv = (pl.get("sigma") or {}).get("vertical_m", float("nan")) * 100
        lines.append(
            f"| {scene} | {ev['median_abs_cm']:.3f} / {ev['std_cm']:.3f} | {ex['median_abs_cm']:.3f} / {ex['std_cm']:.3f} | "
            f"{ex['median_abs_cm'] - ev['median_abs_cm']:+.3f} / {ex['std_cm'] - ev['std_cm']:+.3f} | "
            f"{cov(v):.1f} / {cov(x):.1f} | {eg['median_abs_cm']:.3f} / {eg['std_cm']:.3f} | {eg['mean_cm']:+.3f} | {sv:.2f} |"
        )
    lines += [
        "",
        "The report against each site's own design (default tolerances): median deviation, cm, and the share of",
        "the design within tolerance, % (the issue: within 0.5 percentage points between the frames).",
        "",
        "| scene | median vehicle / exact / GNSS cm | within vehicle / exact / GNSS % | exact - vehicle pp | verdicts |",
        "|---|---|---|---|---|",
    ]
    for scene, v, x, g in rows:
        rv, rx, rg = v["report"], x["report"], g["report"]
        lines.append(
            f"| {scene} | {rv['median_m'] * 100:+.2f} / {rx['median_m'] * 100:+.2f} / {rg['median_m'] * 100:+.2f} | "
            f"{rv['percent_within']:.1f} / {rx['percent_within']:.1f} / {rg['percent_within']:.1f} | "
            f"{rx['percent_within'] - rv['percent_within']:+.2f} | {rv['verdict']} / {rx['verdict']} / {rg['verdict']} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(args.out.read_text())


if __name__ == "__main__":
    main()
