"""Path-based entry points of the calibration commands (what `inspect calibrate ...` calls)."""

from __future__ import annotations

from pathlib import Path

from ..errors import ParameterError
from ..rig import Rig, load_rig
from .board import Board, board_from_spec, load_board


def resolve_board(
    board: str | None, square_m: float | None, board_file: str | Path | None, capture_dir: Path | None = None
) -> Board:
    """The board from ``--board-file``, else ``--board COLSxROWS --square M``, else ``board.yaml`` in the capture folder."""
    if board_file is not None:
        return load_board(board_file)
    if board is not None:
        if square_m is None:
            raise ParameterError("--board needs --square (edge of one square in metres, e.g. 0.03)")
        return board_from_spec(board, square_m)
    for d in (capture_dir, None if capture_dir is None else capture_dir.parent):
        if d is not None and (d / "board.yaml").is_file():
            return load_board(d / "board.yaml")
    raise ParameterError(
        "no board given: pass --board COLSxROWS --square M or --board-file calib/<board>.yaml"
    )


def default_report_dir(out_rig: Path) -> Path:
    return out_rig.parent / "calibration_report"


def c2c(
    capture_dir: Path,
    board: str | None,
    square_m: float | None,
    board_file: Path | None = None,
    rig_path: Path | None = None,
    out: Path | None = None,
    report_dir: Path | None = None,
    **config,
):
    """`inspect calibrate c2c`: see :func:`inspect_cli.calibrate.c2c.run`. ``out`` defaults to ``--rig`` (updated in place) or ./rig.yaml."""
    from . import c2c as step

    b = resolve_board(board, square_m, board_file, Path(capture_dir))
    rig: Rig | None = load_rig(rig_path) if rig_path is not None else None
    out = Path(out) if out is not None else (Path(rig_path) if rig_path is not None else Path("rig.yaml"))
    rep = Path(report_dir) if report_dir is not None else default_report_dir(out)
    return step.run(capture_dir, b, rig=rig, out_rig=out, report_dir=rep, config=step.C2CConfig(**config))
