"""The placement chain measured (issue 19): as-is error in site coordinates with a calibrated rig, from GNSS
alone and with 3 and 5 control points, beside the true rig and the error budget's prediction.

For each scene and seed the site is simulated georeferenced (``--crs EPSG:3006 --site-origin
674000,6580000,30,37 --placement-error 1``: the site-coordinates issue's RTK noise and bias), its rig
calibrated by `inspect calibrate all` on the site's own captures, and both the calibrated rig and the true
rig (truth/rig.yaml) run through prior + survey four times: GNSS alone, ``--control`` with the first 3 and
with the first 5 rows of truth/control.csv (farthest-point order, 1 cm noise), and with the first 5 of rows
1-10 that have a DEM cell in the same rig's GNSS-alone survey (the farthest-apart first rows can lie on the
ragged edge of the sweep, or in a hole of the DEM, that the survey does not cover). Each survey is evaluated as-is against truth/asbuilt.tif on
its DEM's cells (median |e|, std, mean, RMSE, cm) and at the checkpoints: rows 11-20 of truth/control.csv,
which no run uses as control. The budget column is survey.json's ``placement_sigma_cm``.

One calibration per set of captures: the true rig is the first draw of the site's generator and the
calibration captures (a calibration site of their own: ground, wall, container, box) are drawn from it after
the terrain, the survey's frames and scans; where those take the same number of draws, the captures are byte
for byte the same for the scenes of a seed (smooth-slope, crater-slope and flat at the tiny preset; uneven-slope
draws a second noise layer and denser gravel, simulate/scenes.py, and gets captures of its own). The script does
not assume it: it hashes what `calibrate all` reads (calibration/, rig.yaml, truth/rig.yaml) and calibrates
each distinct set once.

    .venv/bin/python tests/benchmarks/bench_placement.py [--preset tiny|standard] [--scenes ...] [--seeds 0 1]

Writes docs/benchmarks/placement.md, again after each site, so that a run cut short leaves the sites it
finished (the doc lists the sites asked for and those done). The sites and their calibrations are made
once under --work and reused (at the standard preset a site takes ~5-10 min to simulate and ~15 min to
calibrate); the priors and surveys are run every time.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from sites import inspect_json, simulated_once
from stamp import commit, header, stamped

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "benchmarks" / "placement.md"
SCENES = ("smooth-slope", "crater-slope", "uneven-slope", "flat")
ORIGIN = "674000,6580000,30,37"
CONTROL_SETS = (0, 3, 5)
"""Control points used: none (GNSS alone), the first 3 and the first 5 rows of truth/control.csv; then
``ON_AREA`` of the first ``CHECKPOINTS_FROM`` rows that the survey with the first 5 found on its area."""
ON_AREA = 5
CHECKPOINTS_FROM = 10
"""Rows from this index on (0-based) are checkpoints: never used as control."""
BUDGET_RATIO = 1.2
"""Target: pooled as-is RMS from GNSS alone within this factor of the pooled budget, either way."""
MEDIAN_5_CM, STD_5_CM = 0.6, 1.0
"""Targets with 5 control points, every scene: as-is median |e| and std, cm."""


@dataclass(frozen=True)
class Run:
    """One survey of one site, evaluated."""

    scene: str
    """Scene name."""
    seed: int
    """Simulator seed."""
    rig: str
    """``calibrated`` (`calibrate all`) or ``true`` (truth/rig.yaml)."""
    control: int
    """Number of control points used (0: GNSS alone)."""
    median_cm: float | None
    """As-is median |error| against truth/asbuilt.tif, cm."""
    std_cm: float | None
    """As-is standard deviation, cm."""
    mean_cm: float | None
    """As-is mean error (survey - truth), cm."""
    rmse_cm: float | None
    """As-is RMSE, cm."""
    budget_cm: float | None
    """survey.json ``placement_sigma_cm`` (None when the survey wrote none)."""
    checkpoints_median_cm: float | None
    """Median |error| at the checkpoints (control.csv rows not used as control by any run), cm; this and the
    figures above are None when the survey refused to run (``fit`` says why)."""
    fit: str = "-"
    """What the control fit did: ``applied``, ``kept: <why>`` when the placement was left as it was, or
    ``refused: <message>`` when the survey stopped (e.g. control points off the surveyed area)."""
    outliers: tuple[str, ...] = ()
    """Control points the fit flagged and left out."""
    off_area: tuple[str, ...] = ()
    """Control points off the surveyed area, left out."""
    on_area: bool = False
    """The control points are the first ``control`` rows of the first ``CHECKPOINTS_FROM`` that the survey with
    the first 5 did not find off its area (not simply the first rows)."""
    sweep_xy_cm: tuple[float, ...] | None = None
    """``--refine-mount`` runs: the first survey's poses' x, y of the camera in the cabin frame, their
    sigmas, and where the simulator put it against the calibrated rig (the part a swing sees,
    ``observable_by_poses``), cm."""

    @property
    def label(self) -> str:
        return f"{self.control} on area" if self.on_area else str(self.control)


def split_control(rows: list[dict], n: int, off_area: tuple[str, ...] | None = None) -> list[dict]:
    """The first ``n`` rows of truth/control.csv (its farthest-point order), as control; with ``off_area``
    (names), the first ``n`` of the rows before the checkpoints that are not off the area."""
    if n > CHECKPOINTS_FROM:
        raise ValueError(f"{n} control points would overlap the checkpoints (rows {CHECKPOINTS_FROM + 1} on)")
    if off_area is None:
        return rows[:n]
    return [r for r in rows[:CHECKPOINTS_FROM] if r.get("name") not in set(off_area)][:n]


def pooled_rms(values) -> float:
    """Root mean square of ``values`` (per-run RMSEs or sigmas): the RMS of the runs pooled with equal weight."""
    v = [float(x) for x in values]
    return math.sqrt(sum(x * x for x in v) / len(v)) if v else float("nan")


def within_ratio(measured: float, predicted: float, factor: float = BUDGET_RATIO) -> bool:
    """Whether ``measured`` is within ``factor`` of ``predicted`` in either direction."""
    if not (predicted > 0 and measured > 0):
        return False
    r = measured / predicted
    return 1.0 / factor <= r <= factor


def _write_csv(path: Path, fields: list[str], rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def _timed(seconds: dict, key: str, *args) -> dict:
    t0 = time.perf_counter()
    out = inspect_json(*args)[0]
    seconds[key] = seconds.get(key, 0.0) + time.perf_counter() - t0
    return out


def capture_hash(site: Path) -> str:
    """sha256 (16 hex digits) of what `calibrate all` reads: calibration/, rig.yaml and truth/rig.yaml."""
    h = hashlib.sha256()
    files = sorted(p for p in (site / "calibration").rglob("*") if p.is_file())
    for f in [*files, site / "rig.yaml", site / "truth" / "rig.yaml"]:
        h.update(f.relative_to(site).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def provision_site(w: Path, scene: str, preset: str, seed: int, cals: Path) -> tuple[Path, Path, dict]:
    """The georeferenced site under ``w`` and its calibrated rig, each made once (cache.json: seconds).

    The calibration is cached under ``cals`` by ``capture_hash``: a site whose captures, nominal and true
    rig are byte for byte those of a site calibrated before reuses that rig (``calibrate all`` would get
    the same inputs); any other is calibrated."""

    def simulate(site: Path) -> float:
        sec: dict = {}
        _timed(
            sec, "simulate", "simulate", site, "--scene", scene, "--preset", preset, "--seed", seed,
            "--crs", "EPSG:3006", "--site-origin", ORIGIN, "--placement-error", "1", "--force",
        )  # fmt: skip
        return sec["simulate"]

    site, cache = simulated_once(w, f"{scene} seed {seed}", simulate)
    key = capture_hash(site)
    c = cals / key
    cal = c / "rig-calibrated.yaml"
    if not cal.is_file():
        print(f"{scene} seed {seed}: calibrate all (captures {key}) ...", file=sys.stderr, flush=True)
        c.mkdir(parents=True, exist_ok=True)
        sec = {}
        tmp = c / "rig-calibrating.yaml"
        _timed(sec, "calibrate", "calibrate", "all", site, "-o", tmp, "--report", c / "report", "--force")
        tmp.rename(cal)
        made = {"seconds": round(sec["calibrate"], 1), "commit": commit(), "site": f"{scene} seed {seed}"}
        (c / "made.json").write_text(json.dumps(made, indent=1) + "\n")
    made = json.loads((c / "made.json").read_text())
    return site, cal, {**cache, "calibrate": made, "captures": key}


def measure_site(w: Path, scene: str, preset: str, seed: int, cals: Path) -> tuple[list[Run], dict]:
    """Every run of one site (rig x control set) and the seconds of each part."""
    site, cal, cache = provision_site(w, scene, preset, seed, cals)
    with open(site / "truth" / "control.csv", newline="") as f:
        reader = csv.DictReader(f)
        fields, rows = list(reader.fieldnames or []), list(reader)
    _write_csv(w / "checkpoints.csv", fields, rows[CHECKPOINTS_FROM:])
    for n in CONTROL_SETS[1:]:
        _write_csv(w / f"control-{n}.csv", fields, split_control(rows, n))
    sec = {
        "simulate": cache["simulate"]["seconds"],
        "calibrate": cache["calibrate"]["seconds"],
        "calibrated_on": cache["calibrate"]["site"],
        "captures": cache["captures"],
    }
    runs = []
    for rig_name, rig in (("calibrated", cal), ("true", site / "truth" / "rig.yaml")):
        prior = w / f"prior-{rig_name}.tif"
        _timed(sec, "prior", "prior", site, "--rig", rig, "-o", prior)
        for n, on_area in [(n, False) for n in CONTROL_SETS] + [(ON_AREA, True)]:
            tag = f"{n}-on-area" if on_area else str(n)
            if on_area:  # the candidates without a DEM cell in this rig's GNSS-alone survey are skipped
                picked = split_control(rows, n, off_dem(w / f"survey-{rig_name}-0" / "dem.tif", rows))
                n = len(picked)  # fewer than 5 when fewer of the candidates are on the DEM: the label says so
                tag_file = f"{rig_name}-{tag}"  # each rig's survey finds its own area
                _write_csv(w / f"control-{tag_file}.csv", fields, picked)
            else:
                tag_file = tag
            out = w / f"survey-{rig_name}-{tag}"
            ctl = ("--control", w / f"control-{tag_file}.csv") if n else ()
            t0 = time.perf_counter()
            _, err = inspect_json(
                "survey", site, "--rig", rig, "--prior", prior, "-o", out, "--force", *ctl, check=False
            )
            sec["survey"] = sec.get("survey", 0.0) + time.perf_counter() - t0
            # A survey that refuses its control points (e.g. off the surveyed area) is a result, not a crash.
            if err:
                why = err.split(".csv: ", 1)[-1]  # the message after the file's name
                runs.append(
                    Run(
                        scene,
                        seed,
                        rig_name,
                        n,
                        None,
                        None,
                        None,
                        None,
                        None,
                        None,
                        "refused: " + why,
                        on_area=on_area,
                    )
                )
                print(f"{scene} seed {seed} {rig_name} control {tag}: {err}", file=sys.stderr, flush=True)
                continue
            e = _timed(sec, "evaluate", "evaluate", out, "--reference", site / "truth" / "asbuilt.tif")
            c = _timed(sec, "evaluate", "evaluate", out, "--reference", w / "checkpoints.csv")
            doc = json.loads((out / "survey.json").read_text())
            budget = doc.get("placement_sigma_cm")
            ctrl = doc.get("control") or {}
            ref = doc.get("mount_refine") or {}
            xy = None
            if n == 0 and "x_m" in ref.get("applied", {}):
                xy = sweep_offset_cm(
                    ref["mount_check_before"], rig, site / "truth" / "rig.yaml", ref["applied"]["boom_deg"]
                )
            runs.append(
                Run(
                    scene, seed, rig_name, n, e["median_abs_cm"], e["std_cm"], e["mean_cm"], e["rmse_cm"],
                    budget, c.get("median_abs_cm"), fit_word(ctrl) if n else "-", tuple(ctrl.get("outliers") or ()),
                    tuple(ctrl.get("off_area") or ()), on_area, xy,
                )
            )  # fmt: skip
            print(
                f"{scene} seed {seed} {rig_name} control {tag}: {e['median_abs_cm']:.2f} / {e['std_cm']:.2f} / "
                f"{e['mean_cm']:+.2f} cm, budget {budget}",
                file=sys.stderr,
                flush=True,
            )
        if rig_name == "calibrated":
            runs.append(unrefined_run(w, site, rig, prior, scene, seed, sec))
    return runs, sec


UNREFINED = "calibrated, --no-refine-mount"
"""The calibrated rig with ``survey --no-refine-mount``: the cabin frame's CAD x, y (s2v's gauge) kept, not
the camera's place the sweep's own poses see (which a site-coordinate survey takes by default,
docs/mount_check.md)."""


def sweep_offset_cm(check: dict, rig: Path, true_rig: Path, boom_deg: float) -> tuple[float, ...]:
    """The poses' x, y (and sigmas, from their fit alone) of a survey's ``mount_check`` beside where the
    simulator put the camera against ``rig`` in the components a swing sees, cm."""
    import numpy as np

    from inspect_cli.geometry import invert
    from inspect_cli.kinematics import T_vehicle_sensor, joints_from_readings
    from inspect_cli.rig import load_rig
    from inspect_cli.survey.mount_check import observable_by_poses
    from inspect_cli.survey.mount_check.motion import rotvec

    a, b = load_rig(rig), load_rig(true_rig)

    def camera(r):  # the left camera in the cabin frame at swing 0 and the sweep's boom reading
        return T_vehicle_sensor(r, joints_from_readings(r, [0.0], [boom_deg], [0.0], [0.0]), "left")[0]

    A, B = camera(a), camera(b)
    delta = np.r_[rotvec((B @ invert(A))[None, :3, :3])[0], B[:3, 3] - A[:3, 3]]
    seen = observable_by_poses(a, boom_deg) @ delta
    est = {e["name"]: e["value"] for e in check["estimates"] if e["reference"] == "poses"}
    cov = np.asarray(check["poses_covariance"], float)
    return (100 * est["x_m"], 100 * est["y_m"], 100 * math.sqrt(cov[1, 1]), 100 * math.sqrt(cov[2, 2]),
            100 * seen[3], 100 * seen[4])  # fmt: skip


def unrefined_run(w: Path, site: Path, rig: Path, prior: Path, scene: str, seed: int, sec: dict) -> Run:
    """GNSS alone with the calibrated rig and ``--no-refine-mount``."""
    out = w / "survey-calibrated-unrefined-0"
    t0 = time.perf_counter()
    _, err = inspect_json(
        "survey", site, "--rig", rig, "--prior", prior, "-o", out, "--force", "--no-refine-mount", check=False
    )
    sec["survey"] = sec.get("survey", 0.0) + time.perf_counter() - t0
    if err:
        print(f"{scene} seed {seed} {UNREFINED}: {err}", file=sys.stderr, flush=True)
        return Run(scene, seed, UNREFINED, 0, None, None, None, None, None, None, "refused: " + err)
    e = _timed(sec, "evaluate", "evaluate", out, "--reference", site / "truth" / "asbuilt.tif")
    c = _timed(sec, "evaluate", "evaluate", out, "--reference", w / "checkpoints.csv")
    doc = json.loads((out / "survey.json").read_text())
    print(
        f"{scene} seed {seed} {UNREFINED}: {e['median_abs_cm']:.2f} / {e['std_cm']:.2f} / {e['mean_cm']:+.2f} cm",
        file=sys.stderr,
        flush=True,
    )
    return Run(
        scene, seed, UNREFINED, 0, e["median_abs_cm"], e["std_cm"], e["mean_cm"], e["rmse_cm"],
        doc.get("placement_sigma_cm"), c.get("median_abs_cm"),
    )  # fmt: skip


def off_dem(dem_path: Path, rows: list[dict]) -> tuple[str, ...]:
    """Names of the control rows with no height on the DEM ``dem_path`` (same frame), as the control fit
    samples it (:func:`inspect_cli.control.surface_z`: small holes bridged)."""
    import numpy as np

    from inspect_cli.control import ControlConfig, surface_z
    from inspect_cli.io.dem import read_dem

    if not dem_path.is_file():
        return ()
    x, y = (np.array([float(r[k]) for r in rows]) for k in "xy")
    z = surface_z(read_dem(dem_path), x, y, ControlConfig().breakline_m)  # EPSG:3006: metres
    return tuple(r["name"] for r, v in zip(rows, z, strict=True) if not np.isfinite(v))


def fit_word(ctrl: dict) -> str:
    """survey.json's ``control`` block in a few words: ``applied``, or ``kept`` and the reason's first clause."""
    if ctrl.get("applied"):
        return "applied"
    why = str(ctrl.get("reason") or "?").split(":")[0].split(" (")[0]
    return "kept: " + why.removeprefix("the correction ")


def left_out(r: Run) -> str:
    """The control points a run left out, by kind."""
    parts = ([f"outlier {', '.join(r.outliers)}"] if r.outliers else []) + (
        [f"off area {', '.join(r.off_area)}"] if r.off_area else []
    )
    return "; ".join(parts) or "-"


def _f(v, digits: int = 2, sign: bool = False) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:+.{digits}f}" if sign else f"{v:.{digits}f}"


def verdicts(runs: list[Run], scenes) -> dict:
    """The targets: pooled RMS against the pooled budget (calibrated rig, GNSS alone), and per scene the
    worst median and std with 5 control points (calibrated rig)."""
    out = {}
    for key, rig in (("gnss", "calibrated"), ("unrefined", UNREFINED)):
        g = [r for r in runs if r.rig == rig and r.control == 0 and r.budget_cm is not None and r.rmse_cm]
        m, b = pooled_rms(r.rmse_cm for r in g), pooled_rms(r.budget_cm for r in g)
        out[key] = {"runs": len(g), "rms_cm": m, "budget_cm": b, "ratio": m / b if b else float("nan"),
                    "pass": within_ratio(m, b)}  # fmt: skip
    per = {}
    for on_area in (False, True):
        for scene in scenes:
            five = [r for r in runs if r.rig == "calibrated" and (r.control == 5 or r.on_area) and r.scene == scene
                    and r.on_area == on_area]  # fmt: skip
            done = [r for r in five if r.median_cm is not None]
            if five:
                md = max((r.median_cm for r in done), default=None)
                sd = max((r.std_cm for r in done), default=None)
                ok = len(done) == len(five) and md <= MEDIAN_5_CM and sd <= STD_5_CM
                per[(scene, "5 on area" if on_area else "5")] = {"runs": len(five), "refused": len(five) - len(done),
                                               "median_cm": md, "std_cm": sd, "pass": ok}  # fmt: skip
    out["five"] = per
    return out


def shared_note(seconds: dict) -> str:
    """Which sites shared one calibration (identical captures), as a sentence for the doc."""
    groups: dict[str, list[str]] = {}
    for (scene, seed), sec in seconds.items():
        groups.setdefault(sec["captures"], []).append(f"{scene} seed {seed}")
    shared = [g for g in groups.values() if len(g) > 1]
    text = f"{len(groups)} distinct set(s) of calibration captures over {len(seconds)} site(s), each calibrated once"
    if shared:
        text += (
            "; the captures are drawn from the site's one generator after the terrain, the survey's frames and "
            "scans, and came out byte for byte the same (so one rig) for: "
            + "; ".join(", ".join(g) for g in shared)
        )
    return text + "."


def render(args, head: str, runs: list[Run], seconds: dict, asked: list[tuple[str, int]]) -> str:
    done = sorted({(r.scene, r.seed) for r in runs}, key=asked.index)
    left = [a for a in asked if a not in done]
    lines = stamped(
        "## Placement chain: as-is in site coordinates with a calibrated rig (`bench_placement.py`)", head
    )
    lines += [
        f"Measured by `.venv/bin/python tests/benchmarks/bench_placement.py --preset {args.preset} --scenes "
        f"{' '.join(args.scenes)} --seeds {' '.join(map(str, args.seeds))}`. Each site simulated with `--crs EPSG:3006",
        f"--site-origin {ORIGIN} --placement-error 1` (RTK noise and bias of the site-coordinates issue); its rig from",
        "`calibrate all` on its own captures, beside the true rig (truth/rig.yaml). " + shared_note(seconds),
        "Control: none (GNSS alone), or `survey --control` with the first 3 / 5 rows of",
        "truth/control.csv (farthest-point order, 1 cm noise), as the issue asks; `5 on area`: the first 5 of rows",
        f"1-{CHECKPOINTS_FROM} that have a DEM cell in the same rig's GNSS-alone survey (the first rows, the farthest apart,",
        "can lie on the ragged edge or in a hole the survey does not cover). As-is against truth/asbuilt.tif on the survey DEM's",
        f"cells, cm; checkpoints: rows {CHECKPOINTS_FROM + 1}-20 of truth/control.csv (never control in any run), median |e| cm, which",
        "includes their 1 cm noise. Budget: survey.json `placement_sigma_cm`. Control fit: survey.json `control`:",
        "`applied`, `kept` (the survey's own test left the placement as it was, so the row equals GNSS alone) or",
        "`refused` (the survey stopped with that message); left out: outliers and points off the surveyed area.",
        "The calibrated rig's surveys in site coordinates refine the camera's place by the sweep's own poses (the",
        f"default, docs/mount_check.md); `{UNREFINED}`: the same rig with that turned off, GNSS alone.",
        "",
        f"Sites done ({len(done)} of {len(asked)}): " + ", ".join(f"{s} seed {d}" for s, d in done) + ".",
    ]
    if left:
        lines.append("Not run (the run was cut short or they were not asked for): " +
                     ", ".join(f"{s} seed {d}" for s, d in left) + ".")  # fmt: skip
    lines += [
        "",
        "| scene | seed | rig | control | median abs | std | mean | RMSE | budget | checkpoints median | control fit | left out |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in runs:
        lines.append(
            f"| {r.scene} | {r.seed} | {r.rig} | {r.label} | {_f(r.median_cm)} | {_f(r.std_cm)} | "
            f"{_f(r.mean_cm, sign=True)} | {_f(r.rmse_cm)} | {_f(r.budget_cm)} | {_f(r.checkpoints_median_cm)} | {r.fit} | "
            f"{left_out(r)} |"
        )
    v = verdicts(runs, [s for s in args.scenes])
    g = v["gnss"]
    lines += [
        "",
        "### Targets",
        "",
        f"From GNSS alone, calibrated rig: pooled as-is RMS over {g['runs']} run(s) {_f(g['rms_cm'])} cm against the",
        f"pooled budget {_f(g['budget_cm'])} cm (RMS of the runs' `placement_sigma_cm`): ratio {_f(g['ratio'])}, target",
        f"within {BUDGET_RATIO}x either way ({1 / BUDGET_RATIO:.2f}-{BUDGET_RATIO:.2f}): "
        + ("**met**" if g["pass"] else "**not met**")
        + (f" (on {g['runs']} of the {len(asked)} runs asked for)" if g["runs"] < len(asked) else "")
        + ". The as-is RMSE also holds the survey's own error, which the budget leaves out.",
        "",
        f"With 5 control points, calibrated rig, every scene: median <= {MEDIAN_5_CM} cm and std <= {STD_5_CM} cm "
        "(worst over the seeds run; a refused survey fails the target):",
        "",
        "| scene | control | runs | refused | worst median | worst std | target |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for (scene, label), p in v["five"].items():
        lines.append(
            f"| {scene} | {label} | {p['runs']} | {p['refused']} | {_f(p['median_cm'])} | {_f(p['std_cm'])} | "
            f"{'met' if p['pass'] else 'not met'} |"
        )
    g = v["unrefined"]
    if g["runs"]:
        lines += [
            "",
            f"For comparison, from GNSS alone with the calibrated rig kept as it is (`{UNREFINED}`: the cabin LiDAR's",
            f"CAD x, y not refined by the sweep): pooled as-is RMS over {g['runs']} run(s) {_f(g['rms_cm'])} cm against",
            f"its own pooled budget {_f(g['budget_cm'])} cm: ratio {_f(g['ratio'])}, "
            + ("met" if g["pass"] else "not met")
            + " (the same target).",
        ]
    rf = [r for r in runs if r.sweep_xy_cm is not None]
    if rf:
        lines += [
            "",
            "### The camera's place from the sweep",
            "",
            "What the first of the calibrated rig's two surveys (GNSS alone) saw of the camera's horizontal place in the",
            "cabin frame against that rig (survey.json `mount_refine.mount_check_before`; sigma: the poses' fit alone,",
            "`poses_covariance`), beside where the simulator put it (truth/rig.yaml against the calibrated rig, the",
            "part a swing sees: `observable_by_poses`), cm. The calibrated rig keeps the cabin LiDAR's x, y at CAD.",
            "",
            "| scene | seed | poses x | poses y | sigma x | sigma y | truth x | truth y | x - truth | y - truth |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in rf:
            x, y, sx, sy, tx, ty = r.sweep_xy_cm
            lines.append(
                f"| {r.scene} | {r.seed} | {_f(x, sign=True)} | {_f(y, sign=True)} | {_f(sx)} | {_f(sy)} | "
                f"{_f(tx, sign=True)} | {_f(ty, sign=True)} | {_f(x - tx, sign=True)} | {_f(y - ty, sign=True)} |"
            )
    t = [r for r in runs if r.rig == "true" and r.control == 0 and r.budget_cm is not None and r.rmse_cm]
    if t:
        lines += [
            "",
            f"True rig from GNSS alone, for comparison: pooled RMS {_f(pooled_rms(r.rmse_cm for r in t))} cm, "
            f"pooled budget {_f(pooled_rms(r.budget_cm for r in t))} cm ({len(t)} run(s)).",
        ]
    lines += [
        "",
        "Seconds per site (simulate and calibrate: when the cached site and rig were made, possibly in an earlier",
        "run; prior: both rigs; survey and evaluate: all eight runs):",
        "",
        "| scene | seed | simulate | calibrate all | rig calibrated on | prior | survey | evaluate |",
        "|---|---:|---:|---:|---|---:|---:|---:|",
    ]
    for s, d in done:
        sec = seconds[(s, d)]
        own = sec["calibrated_on"] == f"{s} seed {d}"
        lines.append(
            f"| {s} | {d} | {_f(sec['simulate'], 0)} | {_f(sec['calibrate'], 0) if own else 'reused'} | "
            f"{sec['calibrated_on']} | "
            + " | ".join(_f(sec.get(k), 0) for k in ("prior", "survey", "evaluate"))
            + " |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="standard", choices=("tiny", "standard"))
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--work", type=Path, default=ROOT.parent / "tmp-bench-placement")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--dry-run", action="store_true", help="Print which sites are cached; measure nothing.")
    args = ap.parse_args()
    # Seed-major: every scene of the first seed before the second, so a run cut short covers every scene.
    asked = [(scene, seed) for seed in args.seeds for scene in args.scenes]
    if args.dry_run:
        cals = args.work / f"calibrations-{args.preset}"
        for scene, seed in asked:
            site = args.work / f"{scene}-{args.preset}-seed{seed}" / "site"
            if not (site / "site.yaml").is_file():
                print(f"{site}: to simulate, then calibrate unless its captures were calibrated before")
                continue
            key = capture_hash(site)
            rig = (cals / key / "rig-calibrated.yaml").is_file()
            print(f"{site}: cached; captures {key}: " + ("calibrated" if rig else "to calibrate"))
        print(f"write {args.out}")
        return
    head = header()
    runs: list[Run] = []
    seconds = {}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for scene, seed in asked:
        w = args.work / f"{scene}-{args.preset}-seed{seed}"
        r, sec = measure_site(w, scene, args.preset, seed, args.work / f"calibrations-{args.preset}")
        runs += r
        seconds[(scene, seed)] = sec
        args.out.write_text(render(args, head, runs, seconds, asked))
        print(f"{scene} seed {seed} done: {sec}", file=sys.stderr, flush=True)
    print(args.out.read_text())


if __name__ == "__main__":
    main()
