"""Against the peer a user would pick instead: COLMAP (through pycolmap) and `inspect survey` on the same frames.

COLMAP: CPU SIFT, sequential matching, incremental mapping with the intrinsics fixed to the true ones;
its cameras are then aligned (Sim3) to the true camera centres and its sparse points' elevations are
compared with truth/asbuilt.tif. Ours: `inspect prior` + `inspect survey` with the true rig on the same
frames, evaluated the same way (as-is and aligned). Each ``--runs FIRST:N`` measures frames FIRST..FIRST+N-1
of the site: by default 20 frames of the middle (minutes) and the whole 140-frame sweep (COLMAP takes
about half an hour on it here).

Run: .venv/bin/python tests/benchmarks/bench_colmap.py [--preset standard] [--runs 60:20 0:140]
Writes docs/benchmarks/colmap.md. Site: ``inspect simulate --scene smooth-slope --preset P --seed 0``
(sites.py, shared with the survey benchmarks).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from bench_survey import evaluate, scene_spec, survey_cmd  # the survey's command line, written once
from host_index import cpu_times, steal_fraction
from sites import INSPECT, add_sites_argument, provision_all, sites_root
from stamp import header, stamped

ROOT = Path(__file__).resolve().parents[2]


def subset_site(site: Path, out: Path, first: int, n: int) -> Path:
    """A site folder holding frames first..first+n-1 of ``site`` (images and everything else linked)."""
    if out.exists():
        shutil.rmtree(out)
    (out / "survey").mkdir(parents=True)
    for name in ("site.yaml", "rig.yaml", "design", "truth", "calibration"):
        (out / name).symlink_to((site / name).resolve())
    for name in ("left", "right", "lidar"):
        (out / "survey" / name).symlink_to((site / "survey" / name).resolve())
    lines = (site / "survey" / "frames.csv").read_text().splitlines()
    (out / "survey" / "frames.csv").write_text(
        "\n".join([lines[0], *lines[1 + first : 1 + first + n]]) + "\n"
    )
    return out


def run_ours(site: Path, work: Path) -> dict:
    rig = site / "truth" / "rig.yaml"
    prior = work / "prior.tif"
    subprocess.run([INSPECT, "-q", "prior", str(site), "--rig", str(rig), "-o", str(prior)], check=True)
    t0 = time.perf_counter()
    r = subprocess.run(
        survey_cmd(site, rig, prior, work / "survey"), check=True, capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    s = json.loads(r.stdout)
    e = evaluate(work / "survey", site)
    # ``seconds``: the survey's own time (survey.json), measured as COLMAP's is (in the process, after
    # the imports); ``wall_s``: the whole ``inspect survey`` command, Python's start-up and imports included.
    return {
        "wall_s": wall,
        "seconds": s["seconds"],
        "area_m2": s["area_m2"],
        "points": s["points"],
        "frames_used": s["frames_used"],
        "eval": e,
    }


def run_colmap(site: Path, work: Path) -> dict:
    import pycolmap
    import yaml

    from inspect_cli.io.dem import read_dem
    from inspect_cli.io.tables import read_frames, read_table
    from inspect_cli.rig import load_rig

    rig = load_rig(site / "truth" / "rig.yaml")
    frames = read_frames(site / "survey" / "frames.csv")
    img_dir = work / "images"
    if work.exists():
        shutil.rmtree(work)
    for cam in ("left", "right"):
        (img_dir / cam).mkdir(parents=True)
        for rel in frames[f"{cam}_image"]:
            (img_dir / cam / Path(rel).name).symlink_to((site / "survey" / rel).resolve())
    db = work / "database.db"
    t0 = time.perf_counter()
    for cam in ("left", "right"):
        c = rig.camera(cam)
        ro = pycolmap.ImageReaderOptions()
        ro.camera_model = "OPENCV"
        fu, fv, pu, pv = c.intrinsics
        k1, k2, p1, p2, _ = c.D
        ro.camera_params = ",".join(str(v) for v in (fu, fv, pu, pv, k1, k2, p1, p2))
        names = [f"{cam}/{Path(r).name}" for r in frames[f"{cam}_image"]]
        pycolmap.extract_features(
            db,
            img_dir,
            image_names=names,
            camera_mode=pycolmap.CameraMode.SINGLE,
            reader_options=ro,
            device=pycolmap.Device.cpu,
        )
    t1 = time.perf_counter()
    pycolmap.match_sequential(db, device=pycolmap.Device.cpu)
    t2 = time.perf_counter()
    opts = pycolmap.IncrementalPipelineOptions()
    opts.ba_refine_focal_length = False
    opts.ba_refine_principal_point = False
    opts.ba_refine_extra_params = False
    recs = pycolmap.incremental_mapping(db, img_dir, work / "sparse", options=opts)
    t3 = time.perf_counter()
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    # True camera centres from truth/poses.csv (T_vehicle_<cam> translations).
    tp = read_table(site / "truth" / "poses.csv", ("frame",))
    idx = {int(f): i for i, f in enumerate(tp["frame"])}
    names, centres = [], []
    for cam in ("left", "right"):
        for f, rel in zip(frames["frame"], frames[f"{cam}_image"], strict=True):
            i = idx[int(f)]
            names.append(f"{cam}/{Path(rel).name}")
            centres.append([tp[f"{cam}_tx_m"][i], tp[f"{cam}_ty_m"][i], tp[f"{cam}_tz_m"][i]])
    ro = pycolmap.RANSACOptions()
    ro.max_error = 0.05
    sim = pycolmap.align_reconstruction_to_locations(rec, names, np.array(centres), 3, ro)
    if sim is None:
        raise RuntimeError("COLMAP reconstruction could not be aligned to the true camera centres")
    rec.transform(sim)
    xyz = np.array([p.xyz for p in rec.points3D.values()])
    dem = read_dem(site / "truth" / "asbuilt.tif")
    dz = xyz[:, 2] - dem.grid.sample(dem.elevation, xyz[:, 0], xyz[:, 1])
    roi = yaml.safe_load((site / "site.yaml").read_text())["roi_vehicle_m"]
    inside = (
        (xyz[:, 0] > roi["xmin"])
        & (xyz[:, 0] < roi["xmax"])
        & (xyz[:, 1] > roi["ymin"])
        & (xyz[:, 1] < roi["ymax"])
    )
    ok = np.isfinite(dz) & inside
    dz = dz[ok]
    cells = np.unique(np.floor(xyz[ok, :2] / 0.05).astype(np.int64), axis=0)
    return {
        "wall_s": t3 - t0,
        "extract_s": t1 - t0,
        "match_s": t2 - t1,
        "map_s": t3 - t2,
        "registered": rec.num_reg_images(),
        "images": 2 * len(frames),
        "points": int(ok.sum()),
        "area_m2": float(len(cells) * 0.05**2),
        "median_abs_cm": float(np.median(np.abs(dz)) * 100),
        "std_cm": float(np.std(dz) * 100),
        "image_size": f"{rig.camera('left').width}x{rig.camera('left').height}",
    }


def measure(site: Path, work: Path, first: int, n: int) -> dict:
    """COLMAP and ours on frames first..first+n-1 of ``site``, with the steal share during each."""
    work.mkdir(parents=True, exist_ok=True)
    sub = subset_site(site, work / "site", first, n)
    c0 = cpu_times()
    ours = run_ours(sub, work)
    c1 = cpu_times()
    col = run_colmap(sub, work / "colmap")
    c2 = cpu_times()
    steal = (steal_fraction(c0, c1) or 0.0, steal_fraction(c1, c2) or 0.0)
    return {"first": first, "frames": n, "ours": ours, "colmap": col, "steal": steal}


def run_md(r: dict) -> list[str]:
    first, n, ours, col, steal = r["first"], r["frames"], r["ours"], r["colmap"], r["steal"]
    e = ours["eval"]
    return [
        f"### Frames {first}-{first + n - 1} ({n} stereo frames, {2 * n} images of {col['image_size']})",
        "",
        "| method | wall s (in process) | wall s (whole command) | area m2 | s/m2 | points | median abs cm | std cm |",
        "|---|---|---|---|---|---|---|---|",
        f"| COLMAP (SIFT, sequential, incremental; {col['registered']}/{col['images']} registered; aligned to true centres) | "
        f"{col['wall_s']:.1f} | | {col['area_m2']:.1f} | {col['wall_s'] / max(col['area_m2'], 1e-9):.2f} | {col['points']:,} | "
        f"{col['median_abs_cm']:.2f} | {col['std_cm']:.2f} |",
        f"| inspect survey ({ours['frames_used']} of the {n} frames used), aligned | {ours['seconds']:.2f} | {ours['wall_s']:.2f} | "
        f"{ours['area_m2']:.1f} | {ours['seconds'] / ours['area_m2']:.3f} | "
        f"{ours['points']:,} | {e['aligned']['median_abs_cm']:.2f} | {e['aligned']['std_cm']:.2f} |",
        f"| inspect survey, as-is | | | | | | {e['median_abs_cm']:.2f} | {e['std_cm']:.2f} |",
        "",
        f"COLMAP stages: extraction {col['extract_s']:.1f} s, matching {col['match_s']:.1f} s, mapping {col['map_s']:.1f} s. "
        f"Speed ratio (COLMAP / ours): {col['wall_s'] / ours['seconds']:.1f}x in process, "
        f"{col['wall_s'] / ours['wall_s']:.1f}x against our whole command; per m2 (in process): "
        f"{(col['wall_s'] / max(col['area_m2'], 1e-9)) / (ours['seconds'] / ours['area_m2']):.1f}x. "
        f"Our whole command's start-up and imports: {ours['wall_s'] - ours['seconds']:.2f} s.",
        f"The hypervisor's steal share of the CPU (/proc/stat) during ours: {100 * steal[0]:.0f} %, during COLMAP's: "
        f"{100 * steal[1]:.0f} %.",
        "",
    ]


def write_md(site_name: str, runs: list[dict], out: Path, head: str, reproduce: str) -> None:
    lines = stamped("## Against COLMAP (pycolmap) on the same frames", head) + [
        f"Site `{site_name}`, true rig for ours, true intrinsics held fixed for COLMAP; elevation error against",
        f"truth/asbuilt.tif inside the ROI. Reproduce: `.venv/bin/python tests/benchmarks/bench_colmap.py{reproduce}`.",
        "",
        "Area: ours is the DEM's valid 5 cm cells; COLMAP's the 5 cm cells holding at least one of its sparse points.",
        "In process: from the call of the library function to its return (COLMAP: extraction + matching + mapping",
        "in pycolmap after its import; ours: survey.json `seconds`). Whole command: ours as a user runs it,",
        "`inspect survey ...` from the shell, Python's start-up and imports included.",
        "",
    ]
    for r in runs:
        lines += run_md(r)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines).rstrip("\n") + "\n")


def _run_arg(text: str) -> tuple[int, int]:
    try:
        first, n = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--runs {text!r}: expected FIRST:N, e.g. 60:20") from None
    if first < 0 or n < 2:
        raise argparse.ArgumentTypeError(f"--runs {text!r}: FIRST >= 0 and N >= 2")
    return first, n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="standard", choices=["tiny", "standard"], help="Preset of the site.")
    ap.add_argument(
        "--runs",
        nargs="+",
        type=_run_arg,
        default=[(60, 20), (0, 140)],
        help="FIRST:N frame ranges to measure.",
    )
    ap.add_argument("--work", type=Path, default=None, help="Scratch folder (default SITES/bench-colmap).")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks" / "colmap.md")
    add_sites_argument(ap)
    a = ap.parse_args()
    root = sites_root(a.sites)
    work = a.work or root / "bench-colmap"
    spec = scene_spec("smooth-slope", a.preset)
    if a.dry_run:
        provision_all([spec], root, dry_run=True)
        print(f"write {a.out}; scratch under {work}")
        return 0
    head = header()
    site = provision_all([spec], root)[spec]
    frames = len((site / "survey" / "frames.csv").read_text().splitlines()) - 1
    bad = [f"{f}:{n}" for f, n in a.runs if f + n > frames]
    if bad:
        print(f"error: --runs {' '.join(bad)}: the site {site} has {frames} frames", file=sys.stderr)
        return 1
    reproduce = (
        ("" if a.preset == "standard" else f" --preset {a.preset}")
        + " --runs "
        + " ".join(f"{f}:{n}" for f, n in a.runs)
    )
    runs = []
    for first, n in a.runs:
        runs.append(measure(site, work / f"frames-{first}-{n}", first, n))
        write_md(spec.name, runs, a.out, head, reproduce)
    print(a.out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
