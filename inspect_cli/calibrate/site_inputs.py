"""The inputs of `calibrate all` checked before any work: the board, the nominal rig, the capture folders of
the steps its sensors allow (calibrate/plan.py) with their index files and every file those name, and the
output report folder.

A missing sweep or a report folder in the way is found in milliseconds, not after the stereo solve, and
nothing is written when an input is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import InputDataError, ParameterError
from ..rig import Rig, load_rig
from .board import Board, load_board
from .lidar_camera import read_capture
from .plan import CalibrationPlan, plan_for
from .stereo_capture import find_image_pairs
from .sweep import read_sweep


@dataclass(frozen=True)
class CalibrationInputs:
    """A site's calibration inputs, read and checked."""

    stereo_dir: Path | None
    """``calibration/stereo``: the stereo pair's checkerboard images (c2c); None when c2c is skipped."""
    lidar_camera_dir: Path | None
    """``calibration/lidar_camera``: ``poses.csv``, images and scans (l2c); None when l2c is skipped."""
    sweep_dir: Path | None
    """``calibration/boom_sweep``: ``sweep.csv`` and scans (l2l, s2v); None when they are skipped."""
    board: Board
    rig: Rig
    """The site's nominal rig, the start of the first step."""
    plan: CalibrationPlan | None = None
    """The steps the rig's sensors allow."""


def _missing_files(capture_dir: Path, columns: dict, prefixes: tuple[str, ...], index: str) -> None:
    """One error naming the first file an index column names that is not there, and how many are missing."""
    missing = [
        capture_dir / str(v)
        for name, values in columns.items()
        if name.startswith(prefixes)
        for v in values
        if not (capture_dir / str(v)).is_file()
    ]
    if missing:
        raise InputDataError(
            f"{capture_dir}/{index} names {len(missing)} file(s) that do not exist, e.g. {missing[0]}"
        )


def find_board(cal: Path) -> Board:
    """The site's ``board.yaml``, beside the stereo images or above them (a missing one is named as a file)."""
    return load_board(
        next(
            (d / "board.yaml" for d in (cal / "stereo", cal) if (d / "board.yaml").is_file()),
            cal / "board.yaml",
        )
    )


def check_inputs(cal: Path, rig_path: Path) -> CalibrationInputs:
    """Read and check every input of the steps the rig allows under ``cal`` (the site's ``calibration/``).

    Raises
    ------
    InputDataError
        A capture folder, index file, file an index names, the board or the rig is missing or unusable.
    RigError
        The rig has no sensors any step can calibrate (:func:`~inspect_cli.calibrate.plan.plan_for`).
    """
    cal = Path(cal)
    if not cal.is_dir():
        raise InputDataError(f"calibration folder not found: {cal} (stereo/, lidar_camera/, boom_sweep/)")
    board = find_board(cal)
    rig = load_rig(rig_path)
    plan = plan_for(rig)
    stereo = cal / "stereo" if plan.runs("c2c") else None
    lidar_camera = cal / "lidar_camera" if plan.runs("l2c") else None
    sweep = cal / "boom_sweep" if plan.runs("l2l") else None
    for d in (stereo, lidar_camera, sweep):
        if d is not None and not d.is_dir():
            raise InputDataError(f"capture folder not found: {d}")
    if stereo is not None:
        ref, other = plan.stereo
        a, b = find_image_pairs(stereo, plan.stereo)
        if not set(a) & set(b):
            raise InputDataError(f"{stereo}: no {ref} and {other} images with matching names")
    if lidar_camera is not None:
        capture = read_capture(lidar_camera, board, rig)
        _missing_files(lidar_camera, capture.columns, ("image_", "scan_"), "poses.csv")
    if sweep is not None:
        cols = read_sweep(sweep, *plan.sweep)
        if len(cols["step"]) < 1:
            raise InputDataError(f"{sweep}/sweep.csv has no rows")
        _missing_files(sweep, cols, ("scan_",), "sweep.csv")
    return CalibrationInputs(stereo, lidar_camera, sweep, board, rig, plan)


def check_report_dir(report_dir: Path, force: bool) -> None:
    """A report folder already there is replaced only with ``force`` (never mixed with a new run's files)."""
    report_dir = Path(report_dir)
    if report_dir.exists() and not report_dir.is_dir():
        raise InputDataError(f"report folder {report_dir} exists and is not a folder")
    if report_dir.exists() and not force:
        raise ParameterError(
            f"report folder exists: {report_dir} (from an earlier run); pass `force` to replace it "
            "or choose another `report_dir`"
        )
