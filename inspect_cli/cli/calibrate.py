"""`inspect calibrate ...`: C2C, L2C, L2L, S2V, all four on a site, the GNSS antenna placement, diff of two rigs, export."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import app, cli_errors, emit, library_words_as_flags

calibrate_app = typer.Typer(
    help="Calibrate the rig from checkerboard captures (paper IV-C) and compare/export rigs.",
    no_args_is_help=True,
)
app.add_typer(calibrate_app, name="calibrate")

_RIG_OUT = typer.Option(None, "-o", "--out", help="rig.yaml to write (default: --rig, updated in place).")
_REPORT = typer.Option(
    None, "--report", help="Report folder (default: calibration_report/ beside the output rig)."
)
_JSON = typer.Option(False, "--json", help="Print the key figures as JSON on stdout.")

FLAGS = {
    "board": "--board",
    "square_m": "--square",
    "board_file": "--board-file",
    "model": "--model",
    "camera": "--camera",
    "lidar": "--lidar",
    "to": "--to",
    "force": "--force",
    "report_dir": "--report",
    "range_offset_prior_sigma_m": "--offset-sigma",
}
"""Library parameter -> the flag that sets it. The calibration library names its parameters in its
messages in backquotes (`square_m`); a command line user typed the flag (--square)."""


@calibrate_app.callback()
def _calibrate() -> None:
    """Calibrate the rig from checkerboard captures (paper IV-C) and compare/export rigs."""


@calibrate_app.command("c2c")
@cli_errors
def c2c_cmd(
    capture_dir: Path = typer.Argument(
        ...,
        help="Folder with the stereo pair's images: left/ and right/ (or left*/right* files), or as --rig names the pair.",
    ),
    board: str = typer.Option(None, "--board", help="Inner corners COLSxROWS, e.g. 9x6."),
    square: float = typer.Option(None, "--square", help="Square edge in metres, e.g. 0.03."),
    board_file: Path = typer.Option(
        None, "--board-file", help="Board YAML (calib/*.yaml) instead of --board/--square."
    ),
    rig: Path = typer.Option(None, "--rig", help="rig.yaml to update (default: write a c2c-only rig)."),
    out: Path = _RIG_OUT,
    report: Path = _REPORT,
    model: str = typer.Option("radtan", "--model", help="radtan (pinhole) or equidistant (fisheye)."),
    refine: bool = typer.Option(
        True,
        "--refine/--no-refine",
        help="Joint refinement of intrinsics + extrinsic after the fixed-intrinsics stereo solve (radtan;"
        " as `calibrate all` does).",
    ),
    as_json: bool = _JSON,
) -> None:
    """Stereo intrinsics and T_right_left from checkerboard image pairs."""
    from ..calibrate import api

    with library_words_as_flags(FLAGS):
        res = api.c2c(capture_dir, board, square, board_file, rig, out, report, model=model, refine=refine)
    emit(res.summary(), as_json, "c2c")


@calibrate_app.command("diff")
@cli_errors
def diff_cmd(
    rig_a: Path = typer.Argument(
        ..., help="First rig.yaml (e.g. the previous calibration or truth/rig.yaml)."
    ),
    rig_b: Path = typer.Argument(..., help="Second rig.yaml."),
    as_json: bool = _JSON,
) -> None:
    """How two calibrations differ: rotation (deg) / translation (m) per transform, focal / principal point (px) per camera."""
    from ..calibrate import diff

    emit(diff.run(rig_a, rig_b).summary(), as_json, f"diff {rig_a} {rig_b}")


@calibrate_app.command("export")
@cli_errors
def export_cmd(
    rig: Path = typer.Argument(..., help="rig.yaml to export."),
    to: str = typer.Option(
        ..., "--to", help="kalibr (camchain), opencv (stereo YAML) or ros (camera_info left/right)."
    ),
    out: Path = typer.Option(
        None, "-o", "--out", help="Output file (folder for ros); default beside the rig."
    ),
    as_json: bool = _JSON,
) -> None:
    """Export the stereo calibration to Kalibr, OpenCV or ROS camera_info."""
    from ..calibrate import export

    with library_words_as_flags(FLAGS):
        res = export.run(rig, to, out)
    emit(res.summary(), as_json, f"export {to}")


@calibrate_app.command("l2c")
@cli_errors
def l2c_cmd(
    capture_dir: Path = typer.Argument(
        ..., help="lidar_camera capture folder (poses.csv, images, PCD scans)."
    ),
    rig: Path = typer.Option(
        ..., "--rig", help="rig.yaml with the cameras (after c2c) and starting extrinsics."
    ),
    out: Path = _RIG_OUT,
    report: Path = _REPORT,
    board_file: Path = typer.Option(
        None, "--board-file", help="Board YAML (default: board.yaml in or above the capture)."
    ),
    camera: list[str] = typer.Option(
        None, "--camera", help="Camera(s) to calibrate (default: the first in poses.csv)."
    ),
    lidar: list[str] = typer.Option(
        None, "--lidar", help="LiDAR(s) to calibrate (default: all in poses.csv)."
    ),
    range_offset: bool = typer.Option(
        True, "--range-offset/--no-range-offset", help="Estimate each LiDAR's range offset jointly."
    ),
    range_offset_sigma: float | None = typer.Option(
        None,
        "--offset-sigma",
        help="1-sigma of every LiDAR's range offset about the rig's value (datasheet range accuracy), m; "
        "default 0.02. The offset kept is the MAP estimate under it.",
    ),
    as_json: bool = _JSON,
) -> None:
    """LiDAR-to-camera extrinsics from board poses (point-to-plane, robust, with covariance)."""
    from ..calibrate import api

    with library_words_as_flags(FLAGS):
        res = api.l2c(
            capture_dir, rig, out, report, board_file, camera, lidar, range_offset, range_offset_sigma
        )
    emit(res.summary(), as_json, "l2c")


@calibrate_app.command("l2l")
@cli_errors
def l2l_cmd(
    capture_dir: Path = typer.Argument(..., help="boom_sweep capture folder (sweep.csv, PCD scans)."),
    rig: Path = typer.Option(..., "--rig", help="rig.yaml (starting estimate, LiDAR range offsets)."),
    report: Path = _REPORT,
    global_init: bool = typer.Option(
        False, "--global-init", help="Start from FPFH + RANSAC instead of the rig."
    ),
    as_json: bool = _JSON,
) -> None:
    """Cabin LiDAR to boom LiDAR at every boom angle of a sweep (planes, then ICP)."""
    from ..calibrate import api

    with library_words_as_flags(FLAGS):
        res = api.l2l(capture_dir, rig, report, global_init)
    emit(res.summary(), as_json, "l2l")


@calibrate_app.command("s2v")
@cli_errors
def s2v_cmd(
    capture_dir: Path = typer.Argument(..., help="boom_sweep capture folder."),
    rig: Path = typer.Option(..., "--rig", help="rig.yaml after c2c and l2c."),
    out: Path = _RIG_OUT,
    report: Path = _REPORT,
    global_init: bool = typer.Option(False, "--global-init", help="l2l starts from FPFH + RANSAC."),
    as_json: bool = _JSON,
) -> None:
    """Boom axis, r_l and every sensor's mount from L2L over the boom sweep."""
    from ..calibrate import api

    with library_words_as_flags(FLAGS):
        res = api.s2v(capture_dir, rig, out, report, global_init)
    emit(res.summary(), as_json, "s2v")


@calibrate_app.command("all")
@cli_errors
def all_cmd(
    site: Path = typer.Argument(..., help="Site folder (site.yaml, rig.yaml, calibration/)."),
    out: Path = typer.Option(
        None, "-o", "--out", help="rig.yaml to write (default: SITE/calibration/rig.yaml)."
    ),
    report: Path = _REPORT,
    force: bool = typer.Option(
        False, "--force", help="Replace an existing report folder (it is never mixed with a new run's files)."
    ),
    as_json: bool = _JSON,
) -> None:
    """c2c, l2c, l2l and s2v in order on a site, starting from its nominal rig.yaml.

    Only the steps the rig's sensors allow run (the others are named with why; what they would have
    calibrated stays at CAD quality). Every input is checked before any work; the report folder is
    written whole or not at all."""
    from ..calibrate import api

    with library_words_as_flags(FLAGS):
        res = api.run_all(site, out, report, force)
    _emit_all(res.summary(), as_json)


@calibrate_app.command("placement")
@cli_errors
def placement_cmd(
    site: Path = typer.Argument(
        ..., help="Site folder with calibration/drive/ and/or calibration/antenna_tape.yaml."
    ),
    rig: Path = typer.Option(
        ..., "--rig", help="The calibrated rig.yaml (with the antenna's CAD T_cabin_gnss)."
    ),
    out: Path = _RIG_OUT,
    tape: Path = typer.Option(
        None, "--tape", help="antenna_tape.yaml (default: SITE/calibration/antenna_tape.yaml when present)."
    ),
    as_json: bool = _JSON,
) -> None:
    """The GNSS antenna's heading offset from a straight drive and its height from a tape (docs/calibration.md)."""
    from ..calibrate import api

    with library_words_as_flags(FLAGS):
        res = api.placement(site, rig, out, tape)
    emit(res.summary(), as_json, "placement")


def _emit_all(summary: dict, as_json: bool) -> None:
    """The whole summary as JSON with --json; on stderr one line per step (the rest is in --json and the report)."""
    import json
    import logging
    import sys

    from rich.table import Table

    from ..jsonutil import to_jsonable
    from ._common import err_console

    if as_json:
        sys.stdout.write(json.dumps(to_jsonable(summary)) + "\n")
        sys.stdout.flush()
    if logging.getLogger("inspect_cli").getEffectiveLevel() > logging.WARNING:
        return
    t = Table(title="calibrate all", title_justify="left")
    for col in ("step", "transform", "residual", "change deg", "change mm", "capture"):
        t.add_column(col)
    for r in summary["overview"]:
        t.add_row(
            r["step"],
            r["name"],
            r["residual"],
            _num(r["change_deg"], 3),
            _num(r["change_mm"], 1),
            r["verdict"],
        )
    err_console.print(t)
    plan = summary.get("plan") or {}
    for s in plan.get("skipped", []):
        err_console.print(f"skipped {s['step']}: {s['why']}", highlight=False)
    if plan.get("skipped") and plan.get("cad_quality"):
        err_console.print(f"at CAD quality: {', '.join(plan['cad_quality'])}", highlight=False)
    pl = summary.get("placement")
    if pl:
        h, sg = pl["heading_offset_deg"], pl["sigmas"]
        err_console.print(
            f"placement ({', '.join(k for k, v in sg['calibrated'].items() if v == 'calibrated') or 'nothing'} "
            f"calibrated): heading offset {h['before']:.3f} -> {h['after']:.3f} deg "
            f"(sigma {sg['heading_offset_deg']:.3f}), antenna height {pl['lever_arm_m']['after'][2]:.3f} m "
            f"(sigma {100 * sg['lever_z_m']:.1f} cm)",
            highlight=False,
        )
    elif (plan.get("placement") or {}).get("why"):
        err_console.print(f"placement not calibrated: {plan['placement']['why']}", highlight=False)
    report = next((summary[s]["report"] for s in ("s2v", "l2c", "c2c") if summary.get(s)), None)
    err_console.print(
        f"rig: {summary['rig']}; report: {Path(report).parent if report else '-'}", highlight=False
    )
    vs = summary.get("vs_truth")
    if vs:
        err_console.print(
            "vs truth: "
            + ", ".join(
                f"{d['name']} {d['rotation_deg']:.3f} deg / {1000 * d['translation_m']:.1f} mm"
                for d in vs["transforms"]
            ),
            highlight=False,
        )


def _num(v: float, digits: int) -> str:
    return "-" if v != v else f"{v:.{digits}f}"
