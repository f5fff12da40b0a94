"""`inspect calibrate placement`: the GNSS antenna's mount on the cabin from the sources that determine it.

The observability study (docs/calibration.md) says which source sees which placement parameter; this
step takes each from the one that sees it and leaves the rest at the rig's value and sigma:

- the baseline's **heading offset** from a straight drive of the tracks seen by GNSS and the cameras
  (calibrate/drive.py: ``calibration/drive/``);
- the antenna's **height** on the cabin (and, when measured, its x, y) from a tape or total station
  (calibrate/antenna_tape.py: ``calibration/antenna_tape.yaml`` or a file given);

and writes ``T_cabin_gnss`` with a covariance (source ``drive+tape``, ``drive`` or ``tape``), which the error budget
(survey/placement_budget.py) takes instead of the CAD assumptions for what was calibrated. What is not
calibrated keeps the CAD sigmas of :class:`survey.placement_budget.BudgetAssumptions` in that covariance.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputDataError
from ..geometry import make_T, rot_z
from ..io.gnss import read_gnss
from ..placement import GNSS_ANTENNA, units_scale
from ..placement_model import CAD_HEADING_OFFSET_DEG, CAD_LEVER_ARM_M
from ..rig import Rig, Transform, save_rig
from .antenna_tape import AntennaTape, read_tape
from .drive import DriveConfig, DriveResult, solve_drive

log = logging.getLogger(__name__)

SOURCES = ("drive", "tape")
"""``T_cabin_gnss``'s source once this step wrote it: the sources used, joined by ``+`` (``drive+tape``); the
error budget reads ``drive`` in it as a heading offset found in the rig's camera chain."""
TAPE_FILE = "antenna_tape.yaml"
"""The taped antenna height in a site's calibration/ folder."""


@dataclass(frozen=True)
class PlacementCalibration:
    """What the drive and the tape gave, and the rig they were written into."""

    rig: Rig
    """The rig with the calibrated ``T_cabin_gnss`` (and its covariance)."""
    drive: DriveResult | None
    """None: no drive capture (the heading offset kept)."""
    tape: AntennaTape | None
    """None: no tape (the lever arm kept)."""
    T_cabin_gnss_before: np.ndarray
    """4x4, the rig's mount before."""
    sigmas: dict
    """1-sigma now stated for ``heading_offset_deg`` and ``lever_x_m``, ``lever_y_m``, ``lever_z_m``, and
    whether each is ``calibrated`` or kept (``cad``)."""
    out_rig: Path | None

    def summary(self) -> dict:
        T0, T1 = self.T_cabin_gnss_before, self.rig.T("T_cabin_gnss")
        h0 = math.degrees(math.atan2(T0[1, 0], T0[0, 0]))
        h1 = math.degrees(math.atan2(T1[1, 0], T1[0, 0]))
        return {
            "heading_offset_deg": {"before": h0, "after": h1},
            "lever_arm_m": {"before": T0[:3, 3].tolist(), "after": T1[:3, 3].tolist()},
            "sigmas": dict(self.sigmas),
            "drive": None if self.drive is None else self.drive.summary(),
            "tape": None if self.tape is None else self.tape.summary(),
            "rig": None if self.out_rig is None else str(self.out_rig),
        }


def _primary_tape(path: Path) -> AntennaTape:
    """The tape file, read and checked to be of the primary antenna (the one the placement fits)."""
    tp = read_tape(path)
    if tp.antenna != GNSS_ANTENNA:
        raise InputDataError(
            f"{path}: antenna {tp.antenna!r}: the placement uses the primary antenna '{GNSS_ANTENNA}'"
        )
    return tp


def unavailable(calibration_dir: Path, rig: Rig, crs) -> str | None:
    """Why `calibrate all` cannot run this step on ``calibration_dir`` (None: it can).

    The tape file and the drive's gnss.csv, when present, are read here, so a bad one stops `calibrate all`
    before any other step's work (a drive that turns out degenerate, e.g. not straight, is found only by
    its solve: `calibrate all` then keeps the camera chain and says why the placement was not calibrated).
    """
    cdir = Path(calibration_dir)
    has_drive = (cdir / "drive" / "gnss.csv").is_file()
    has_tape = (cdir / TAPE_FILE).is_file()
    if not (has_drive or has_tape):
        return f"no drive capture (drive/gnss.csv) and no {TAPE_FILE} in {cdir}"
    if "T_cabin_gnss" not in rig.transforms:
        return "the rig has no GNSS antenna (T_cabin_gnss)"
    if crs is None:
        return "the site has no crs (the drive's GNSS fixes need one)"
    if has_drive and not rig.cameras:
        return "the rig has no camera (the drive's direction of travel is the cameras')"
    if has_tape:
        _primary_tape(cdir / TAPE_FILE)
    if has_drive:
        read_gnss(cdir / "drive" / "gnss.csv")
        if not (cdir / "drive" / "frames.csv").is_file():
            raise InputDataError(f"{cdir / 'drive'}: gnss.csv without frames.csv (the drive's stereo frames)")
    return None


def run(
    calibration_dir: Path,
    rig: Rig,
    crs,
    tape: Path | None = None,
    out_rig: Path | None = None,
    config: DriveConfig = DriveConfig(),
) -> PlacementCalibration:
    """Calibrate ``T_cabin_gnss`` from ``calibration_dir``'s drive and a tape, and write the rig.

    Parameters
    ----------
    calibration_dir : a site's calibration/ (``drive/`` with frames.csv and gnss.csv; ``antenna_tape.yaml``).
    rig : the calibrated rig (its camera chain is what the heading offset is found against).
    crs : the site CRS of the drive's fixes (its units); None is refused (GNSS needs one).
    tape : antenna_tape.yaml to use instead of ``calibration_dir``'s.
    out_rig : where to write the rig (None: not written).
    config : what a usable drive is.
    """
    cdir = Path(calibration_dir)
    tape_path = Path(tape) if tape is not None else cdir / TAPE_FILE
    if tape is None and not tape_path.is_file():
        tape_path = None
    tp = (
        None if tape_path is None else _primary_tape(tape_path)
    )  # every input checked before the drive's work
    if "T_cabin_gnss" not in rig.transforms:
        raise InputDataError(
            f"{rig.source or 'the rig'}: no T_cabin_gnss (the primary antenna's place on the cabin, x along the "
            "baseline): add its CAD value to rig.yaml first"
        )
    if crs is None:
        raise InputDataError(
            f"{cdir.parent / 'site.yaml'}: no crs: the drive's GNSS fixes need the site's CRS"
        )
    drive_dir = cdir / "drive"
    if not (drive_dir / "gnss.csv").is_file() and tape_path is None:
        raise InputDataError(
            f"{cdir}: neither a drive capture (drive/gnss.csv, drive/frames.csv) nor {TAPE_FILE}: nothing "
            "determines the antenna's mount (docs/calibration.md, what a user records)"
        )
    T0 = rig.T("T_cabin_gnss")
    old = rig.transforms["T_cabin_gnss"]
    C0 = None if old.covariance is None else np.asarray(old.covariance, np.float64)

    def prior(i: int, cad: float) -> float:
        again = C0 is not None and set(old.source.split("+")) <= set(SOURCES)
        return math.sqrt(C0[i, i]) if again else cad

    R, t = T0[:3, :3].copy(), T0[:3, 3].copy()
    s_rot = [math.radians(CAD_HEADING_OFFSET_DEG)] * 2 + [prior(2, math.radians(CAD_HEADING_OFFSET_DEG))]
    s_t = [prior(3, CAD_LEVER_ARM_M), prior(4, CAD_LEVER_ARM_M), prior(5, CAD_LEVER_ARM_M)]
    what = {"heading_offset": "cad", "lever_x": "cad", "lever_y": "cad", "lever_z": "cad"}
    drive = None
    if (drive_dir / "gnss.csv").is_file():
        drive = solve_drive(drive_dir, rig, units_scale(crs), config)
        h0 = math.atan2(T0[1, 0], T0[0, 0])
        R = rot_z(math.radians(drive.heading_offset_deg) - h0) @ R
        s_rot[2] = math.radians(drive.heading_offset_sigma_deg)
        what["heading_offset"] = "calibrated"
        log.info(
            "drive: heading offset %.3f deg (was %.3f), sigma %.3f deg",
            drive.heading_offset_deg,
            math.degrees(h0),
            drive.heading_offset_sigma_deg,
        )
    else:
        log.warning("%s: no drive capture: the antenna's heading offset stays the rig's", drive_dir)
    if tp is not None:
        t[2], s_t[2] = tp.height_m, tp.height_sigma_m
        what["lever_z"] = "calibrated"
        if tp.x_m is not None:
            t[0], t[1] = tp.x_m, tp.y_m
            s_t[0] = s_t[1] = tp.xy_sigma_m
            what["lever_x"] = what["lever_y"] = "calibrated"
    else:
        log.warning("no %s: the antenna's height stays the rig's (a swing cannot see it)", TAPE_FILE)
    used = [n for n, got in (("drive", drive is not None), ("tape", tp is not None)) if got]
    C = np.diag(np.r_[s_rot, s_t] ** 2)
    new = rig.with_transform(
        Transform("T_cabin_gnss", make_T(R, t), covariance=C, source="+".join(used), frames=old.frames)
    )
    sig = {
        "heading_offset_deg": math.degrees(s_rot[2]),
        "lever_x_m": s_t[0],
        "lever_y_m": s_t[1],
        "lever_z_m": s_t[2],
        "calibrated": what,
    }
    if out_rig is not None:
        save_rig(new, out_rig)
    return PlacementCalibration(new, drive, tp, T0, sig, None if out_rig is None else Path(out_rig))
