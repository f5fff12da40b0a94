"""Which placement parameters each source determines (issue 19): the Jacobian of the observations with
respect to the eleven placement parameters (inspect_cli/placement_model.py), its singular values and
null space, and each parameter's 1-sigma, for the sources a user can record or measure.

The geometry is the simulator's: the CAD antenna mount (rear right roof corner, 1.8 m baseline across
the roof), a level machine at E 674,000 N 6,580,000 (EPSG:3006) with its x axis at grid azimuth 37 deg,
the receiver's stated sigmas (1.4 cm per horizontal axis, 2.5 cm vertical, 0.071 deg heading per fix,
10 Hz). Sources:

- swing: the survey sweep's 60 s swing from -30 to +30 deg (eased), fixes and headings;
- drive: the tracks driving 10 m straight ahead in 20 s with the cabin still, fixes and headings
  (the distance travelled from the cameras' stereo odometry);
- cameras: the direction of that drive seen by the cameras (visual odometry of the ground): the cabin's
  yaw against the tracks, 0.05 deg;
- tape: the antenna's height above the ground under the machine (the vehicle origin), 1 cm;
- total station: the antenna's lever arm on the cabin, 3 mm per axis, and its baseline from both
  antennas (3 mm each over 1.8 m: 0.14 deg), in the frame of the calibrated sensors;
- control points: 5 rover points (1 cm) spread over a 25 deg slope in the ROI (x 3..9 m, y -3..3 m).

    .venv/bin/python tests/benchmarks/bench_observability.py [--out docs/benchmarks/observability.md]

Seconds; no simulated site is needed.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from stamp import header, stamped  # noqa: E402

from inspect_cli.georef import T_site_vehicle_from  # noqa: E402
from inspect_cli.placement_model import (  # noqa: E402
    PARAMETERS,
    Fixes,
    control_rows,
    drive_direction_rows,
    fix_jacobian,
    index,
    null_space,
    rotation,
    swing_null_directions,
    theta_of,
)
from inspect_cli.simulate import rigs  # noqa: E402

OUT = ROOT / "docs" / "benchmarks" / "observability.md"
SIGMA_FIX = (math.hypot(0.01, 0.01), math.hypot(0.02, 0.015), math.hypot(0.05, 0.05))
"""The simulator's stated sigmas per fix: horizontal per axis (m), vertical (m), heading (deg)."""
SCALE = np.array([0.01] * 3 + [math.radians(0.1)] * 3 + [0.01] * 3 + [math.radians(0.1)] * 2)
"""Columns per 1 cm and per 0.1 deg (0.1 deg at 6 m is 1 cm): singular values comparable across units."""


def setup() -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The true parameter vector and each source's normalised Jacobian rows (11 columns, :data:`SCALE`)."""
    T = T_site_vehicle_from(674_000.0, 6_580_000.0, 30.0, 37.0)
    theta = theta_of(T, rigs.nominal_T_cabin_gnss(), 0.0)
    s_h, s_v, s_hd = SIGMA_FIX

    def fixes(swing_rad, along_m):
        n = len(swing_rad)
        return Fixes(swing_rad, along_m, np.tile([s_h, s_h, s_v], (n, 1)), np.full(n, s_hd))

    t = np.arange(0.0, 60.0, 0.1)
    swing = np.radians(-30.0 + 60.0 * (1 - np.cos(np.pi * t / 60.0)) / 2)
    sweep = fix_jacobian(theta, fixes(swing, np.zeros_like(t)))
    td = np.arange(0.0, 20.0, 0.1)
    drive = fix_jacobian(theta, fixes(np.zeros_like(td), td / 2.0))
    cams = drive_direction_rows(1, 0.05)
    tape = np.zeros((1, len(PARAMETERS)))
    tape[0, index("lever_z")] = 1 / 0.01
    ts = np.zeros((4, len(PARAMETERS)))
    for i, name in enumerate(("lever_x", "lever_y", "lever_z")):
        ts[i, index(name)] = 1 / 0.003
    ts[3, index("heading_offset")] = 1 / math.atan(0.003 * math.sqrt(2) / rigs.GNSS_BASELINE_M)
    # Five control points over the ROI on a 25 deg slope falling away from the machine (vehicle x).
    xv = np.array([[4.0, -2.0], [4.0, 2.0], [6.0, 0.0], [8.0, -2.5], [8.0, 2.5]])
    a = math.tan(math.radians(25.0))
    pv = np.c_[xv, -a * xv[:, 0]]
    R = rotation(theta)
    ps = pv @ R.T + theta[:3]
    grad = np.broadcast_to(-a * R[:2, 0], (len(ps), 2))
    cp = control_rows(theta, ps, grad, 0.01)
    rows = {"swing": sweep, "drive": drive, "cameras": cams, "tape": tape, "total station": ts, "control": cp}
    return theta, {k: v * SCALE for k, v in rows.items()}


COMBOS = (
    ("swing", ("swing",)),
    ("swing + drive", ("swing", "drive")),
    ("swing + drive + cameras", ("swing", "drive", "cameras")),
    ("swing + drive + cameras + tape", ("swing", "drive", "cameras", "tape")),
    ("swing + total station", ("swing", "total station")),
    ("swing + control points", ("swing", "control")),
)


def functionals(theta: np.ndarray) -> dict[str, np.ndarray]:
    """Derived quantities a survey needs (rows over the scaled parameters): what each combination pins."""
    L = theta[6:9]
    r = np.hypot(L[0], L[1])
    f = {}
    u = np.zeros(len(PARAMETERS))
    u[index("lever_x")], u[index("lever_y")] = L[0] / r, L[1] / r
    f["lever-arm radius (cm)"] = u
    u = np.zeros(len(PARAMETERS))
    u[index("yaw")] = u[index("swing_offset")] = 1.0
    f["survey azimuth: yaw + swing offset (0.1 deg)"] = u
    return f


def analyse(J: np.ndarray, theta: np.ndarray, rtol: float = 1e-9) -> dict:
    s, N = null_space(J, rtol)
    cov = np.linalg.pinv(J.T @ J, rcond=rtol**2)
    det = np.linalg.norm(N, axis=1) < 1e-6 if N.size else np.ones(len(PARAMETERS), bool)
    sig = np.where(det, np.sqrt(np.clip(np.diag(cov), 0, None)), np.inf)
    fun = {}
    for name, u in functionals(theta).items():
        ok = not N.size or np.linalg.norm(N.T @ u) < 1e-6 * np.linalg.norm(u)
        fun[name] = float(np.sqrt(u @ cov @ u)) if ok else math.inf
    return {"s": s, "N": N, "sigma": sig, "functionals": fun}


def _cell(v: float, scale: float = 1.0) -> str:
    return "not determined" if not np.isfinite(v) else f"{v * scale:.3g}"


def _direction(v: np.ndarray) -> str:
    v = v / np.max(np.abs(v))
    return " ".join(f"{x:+.2f} {PARAMETERS[i]}" for i, x in enumerate(v) if abs(x) > 1e-3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    head = header()
    theta, rows = setup()
    res = {name: analyse(np.concatenate([rows[k] for k in ks]), theta) for name, ks in COMBOS}
    lines = stamped("## Observability of the placement parameters (`placement_model`)", head)
    lines += [
        "Jacobian of the normalised observations with respect to the eleven placement parameters, columns per",
        "1 cm (translations, lever arm) and per 0.1 deg (angles); the simulator's geometry and stated sigmas",
        "(tests/benchmarks/bench_observability.py's docstring gives the sources). A parameter is *not determined*",
        "when it has a component along the null space (singular values below 1e-9 of the largest).",
        "",
        "### 1-sigma of each parameter (cm or deg)",
        "",
        "| parameter | " + " | ".join(name for name, _ in COMBOS) + " |",
        "|---|" + "---:|" * len(COMBOS),
    ]
    for j, p in enumerate(PARAMETERS):
        unit = 0.1 if j in (3, 4, 5, 9, 10) else 1.0
        lines.append(f"| {p} | " + " | ".join(_cell(res[n]["sigma"][j], unit) for n, _ in COMBOS) + " |")
    for f in functionals(theta):
        unit = 0.1 if "deg" in f else 1.0
        label = f.replace(" (0.1 deg)", " (deg)")
        lines.append(
            f"| {label} | " + " | ".join(_cell(res[n]["functionals"][f], unit) for n, _ in COMBOS) + " |"
        )
    lines += ["", "### Singular values and null space", ""]
    for name, _ in COMBOS:
        r = res[name]
        lines.append(f"- **{name}**: singular values " + ", ".join(f"{x:.3g}" for x in r["s"]))
        if r["N"].size:
            for v in r["N"].T:
                lines.append(f"  - null direction: {_direction(v)}")
        else:
            lines.append("  - full rank")
    lines += [
        "",
        "The SVD's null basis is any mix of the directions that span it. The predicted ones",
        "(`placement_model.swing_null_directions`), each as |J n| / |J| |n| (0: unseen) for every combination:",
        "",
        "| direction | " + " | ".join(name for name, _ in COMBOS) + " |",
        "|---|" + "---:|" * len(COMBOS),
    ]
    for d, n in swing_null_directions(theta).items():
        u = n / SCALE
        cells = []
        for _, ks in COMBOS:
            J = np.concatenate([rows[k] for k in ks])
            cells.append(f"{np.linalg.norm(J @ u) / (np.linalg.norm(J, 2) * np.linalg.norm(u)):.1e}")
        lines.append(f"| {d} | " + " | ".join(cells) + " |")
    lines.append("")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print(args.out)


if __name__ == "__main__":
    main()
