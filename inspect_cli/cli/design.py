"""`inspect design info FILE`: what a design file holds, every figure computed from its geometry."""

from __future__ import annotations

import json
import sys

import typer
from rich.table import Table

from ..jsonutil import to_jsonable
from ._common import app, cli_errors, err_console, log

design_app = typer.Typer(
    help="Design surfaces (LandXML, GeoTIFF, points, meshes, plane:...).", no_args_is_help=True
)
app.add_typer(design_app, name="design")


@design_app.callback()
def _design() -> None:
    """Design surfaces (LandXML, GeoTIFF, points, meshes, plane:...)."""


def _print_table(summary: dict) -> None:
    keys = ("points", "faces", "area_2d_m2", "area_3d_m2", "z_min_m", "z_max_m", "units", "crs")
    t = Table(title=f"design {summary['file']}", title_justify="left")
    t.add_column("surface")
    for s in summary["surfaces"]:
        t.add_column(s["name"], justify="right")
    for k in keys:
        t.add_row(k, *(f"{s[k]:.3f}" if isinstance(s[k], float) else str(s[k]) for s in summary["surfaces"]))
    for k in ("xmin_m", "xmax_m", "ymin_m", "ymax_m"):
        t.add_row(k, *(f"{s['extent'][k]:.3f}" if s["extent"] else "unbounded" for s in summary["surfaces"]))
    err_console.print(t)


@design_app.command("info")
@cli_errors
def info(
    file: str = typer.Argument(
        ..., help="Design: LandXML .xml, GeoTIFF .tif, points .csv/.xyz, mesh .ply, or plane:..."
    ),
    surface: str | None = typer.Option(None, "--surface", help="Only this surface of a LandXML file."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON on stdout."),
) -> None:
    """Point/face counts, 2D/3D area of the visible faces, elevation range, extent, units and CRS per surface."""
    from ..design import design_info

    summary = to_jsonable(design_info(file, surface))
    if as_json:
        sys.stdout.write(json.dumps(summary) + "\n")
    if log.getEffectiveLevel() <= 30:
        _print_table(summary)
