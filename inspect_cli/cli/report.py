"""`inspect report OUT --design FILE -o REPORT_DIR`: as-built against design, for the site engineer."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import typer
from rich.markup import escape

from ._common import app, cli_errors, err_console, log

VERDICT_STYLE = {"pass": "bold green", "fail": "bold red", "inconclusive": "bold yellow"}


@app.command("report")
@cli_errors
def report(
    out: Path = typer.Argument(..., help="Survey output folder (with dem.tif) or a DEM .tif/.npz."),
    design: str = typer.Option(
        ...,
        "--design",
        help="Design: LandXML .xml, GeoTIFF, points .csv/.xyz, mesh .ply, or plane:X0,Y0,Z0,AZ_DEG,GRADE_PCT.",
    ),
    output: Path = typer.Option(
        ..., "-o", "--out", "--output", help="Report folder to write (--output: the old name)."
    ),
    tolerance: str = typer.Option(
        "-3cm,+3cm",
        "--tolerance",
        help="Lower,upper limit of as-built minus design with a unit: -3cm,+3cm, 30mm (one value: +-), "
        "0.03m; a number without a unit is metres (above 0.5 it is refused as a likely unit slip).",
    ),
    checkpoints: Path | None = typer.Option(
        None,
        "--checkpoints",
        help="Independent check points (x,y,z[,name] or easting,northing,elevation header; docs/formats.md "
        "'Point files'): RMSE and LE90.",
    ),
    checkpoint_columns: str | None = typer.Option(
        None,
        "--checkpoint-columns",
        help="Column order of a --checkpoints file without a header: P name, E easting, N northing, Z height, "
        "D description, e.g. PNEZD (Civil 3D) or PENZD.",
    ),
    surface: str | None = typer.Option(None, "--surface", help="Surface of a LandXML file holding several."),
    section: str | None = typer.Option(
        None, "--section", help="Extra cross-section X1,Y1,X2,Y2: coordinates in the DEM's frame, metres."
    ),
    export_grid: bool = typer.Option(
        False, "--export-grid", help="Also write the terrain grid pseudo-image (PNG + .npy)."
    ),
    fail_on: str | None = typer.Option(
        None,
        "--fail-on",
        help="fail | inconclusive: exit 3 when the verdict is fail (or, with inconclusive, fail or "
        "inconclusive), for scripts. Default: exit 0 whenever the report was written.",
    ),
    force: bool = typer.Option(False, "--force", help="Replace the report folder if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the key figures as JSON on stdout."),
) -> None:
    """Deviation map, statistics, volumes, hotspots, cross-sections and a self-contained report.html.

    The verdict and its reasons are printed on stderr; --fail-on makes the exit code follow it.
    """
    from ..errors import ParameterError
    from ..jsonutil import to_jsonable
    from ..report import ReportConfig, key_figures, run
    from ..report.config import parse_section, parse_tolerance
    from ..report.terminal import FAIL_ON, exit_code

    if fail_on is not None and fail_on not in FAIL_ON:
        raise ParameterError(f"--fail-on {fail_on}: expected one of {', '.join(FAIL_ON)}")
    cfg = ReportConfig(
        tolerance_m=parse_tolerance(tolerance, "--tolerance"),
        section=parse_section(section, "--section"),
        export_grid=export_grid,
    )
    res = run(
        out, design, output, cfg, surface=surface, checkpoints=checkpoints, force=force,
        checkpoint_columns=checkpoint_columns,
    )  # fmt: skip
    if as_json:
        sys.stdout.write(json.dumps(to_jsonable(key_figures(res.summary))) + "\n")
        sys.stdout.flush()
    print_verdict(res)
    code = exit_code(res.verdict, fail_on)
    if code:
        raise typer.Exit(code)


def print_verdict(res) -> None:
    """The verdict block of ``report.verdict_lines`` on stderr (unless -q), its first line coloured."""
    from ..report import verdict_lines

    if log.getEffectiveLevel() > logging.WARNING:
        return
    first, *rest = verdict_lines(res)
    err_console.print(f"[{VERDICT_STYLE[res.verdict]}]{escape(first)}[/]", highlight=False, soft_wrap=True)
    for line in rest:
        err_console.print(line, markup=False, highlight=False, soft_wrap=True)
