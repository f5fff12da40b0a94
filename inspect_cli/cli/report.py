"""`inspect report OUT --design FILE -o REPORT_DIR`: as-built against design, for the site engineer."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import app, cli_errors, emit


@app.command("report")
@cli_errors
def report(
    out: Path = typer.Argument(..., help="Survey output folder (with dem.tif) or a DEM .tif/.npz."),
    design: str = typer.Option(
        ...,
        "--design",
        help="Design: LandXML .xml, GeoTIFF, points .csv/.xyz, mesh .ply, or plane:X0,Y0,Z0,AZ_DEG,GRADE_PCT.",
    ),
    output: Path = typer.Option(..., "-o", "--output", help="Report folder to write."),
    tolerance: str = typer.Option(
        "-0.03,+0.03",
        "--tolerance",
        help="Lower,upper limit of as-built minus design, metres (or one value: +-).",
    ),
    checkpoints: Path | None = typer.Option(
        None, "--checkpoints", help="CSV x,y,z[,name] of independent check points: RMSE and LE90."
    ),
    surface: str | None = typer.Option(None, "--surface", help="Surface of a LandXML file holding several."),
    section: str | None = typer.Option(None, "--section", help="Extra cross-section X1,Y1,X2,Y2 (metres)."),
    export_grid: bool = typer.Option(
        False, "--export-grid", help="Also write the terrain grid pseudo-image (PNG + .npy)."
    ),
    force: bool = typer.Option(False, "--force", help="Replace the report folder if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the key figures as JSON on stdout."),
) -> None:
    """Deviation map, statistics, volumes, hotspots, cross-sections and a self-contained report.html."""
    from ..report import ReportConfig, key_figures, run
    from ..report.config import parse_section, parse_tolerance

    cfg = ReportConfig(
        tolerance_m=parse_tolerance(tolerance), section=parse_section(section), export_grid=export_grid
    )
    res = run(out, design, output, cfg, surface=surface, checkpoints=checkpoints, force=force)
    emit(key_figures(res.summary), as_json, f"report {output}")
