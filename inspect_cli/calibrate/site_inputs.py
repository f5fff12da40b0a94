"""The inputs of `calibrate all` checked before any work: the board, the nominal rig, the three capture
folders with their index files and every file those name, and the output report folder.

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
from .stereo_capture import find_image_pairs
from .sweep import read_sweep

SWEEP_SOURCE = "lidar_boom"
"""The LiDAR the boom sweep registers onto the cabin's (``T_lidar_cabin_lidar_boom``)."""
SWEEP_TARGET = "lidar_cabin"


@dataclass(frozen=True)
class CalibrationInputs:
    """A site's calibration inputs, read and checked."""

    stereo_dir: Path
    """``calibration/stereo``: left and right checkerboard images (c2c)."""
    lidar_camera_dir: Path
    """``calibration/lidar_camera``: ``poses.csv``, images and scans (l2c)."""
    sweep_dir: Path
    """``calibration/boom_sweep``: ``sweep.csv`` and scans (l2l, s2v)."""
    board: Board
    rig: Rig
    """The site's nominal rig, the start of c2c."""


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
    """Read and check every input of the four steps under ``cal`` (the site's ``calibration/``).

    Raises
    ------
    InputDataError
        A capture folder, index file, file an index names, the board or the rig is missing or unusable.
    """
    cal = Path(cal)
    if not cal.is_dir():
        raise InputDataError(f"calibration folder not found: {cal} (stereo/, lidar_camera/, boom_sweep/)")
    board = find_board(cal)
    rig = load_rig(rig_path)
    stereo, lidar_camera, sweep = cal / "stereo", cal / "lidar_camera", cal / "boom_sweep"
    for d in (stereo, lidar_camera, sweep):
        if not d.is_dir():
            raise InputDataError(f"capture folder not found: {d}")
    left, right = find_image_pairs(stereo)
    if not set(left) & set(right):
        raise InputDataError(f"{stereo}: no left and right images with matching names")
    capture = read_capture(lidar_camera, board, rig)
    _missing_files(lidar_camera, capture.columns, ("image_", "scan_"), "poses.csv")
    cols = read_sweep(sweep, SWEEP_SOURCE, SWEEP_TARGET)
    for lid in (SWEEP_SOURCE, SWEEP_TARGET):
        if lid not in rig.lidars:
            raise InputDataError(f"rig '{rig.name}' has no lidar '{lid}' (the boom sweep needs it)")
    if len(cols["step"]) < 1:
        raise InputDataError(f"{sweep}/sweep.csv has no rows")
    _missing_files(sweep, cols, ("scan_",), "sweep.csv")
    return CalibrationInputs(stereo, lidar_camera, sweep, board, rig)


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
