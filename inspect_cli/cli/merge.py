"""`inspect merge SURVEY_DIR... -o OUT`: station surveys of one cut, co-registered on their overlaps and fused."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import app, cli_errors, emit


@app.command()
@cli_errors
def merge(
    surveys: list[Path] = typer.Argument(
        ..., help="Survey folders (dem.tif, cloud.las, survey.json), one per station."
    ),
    out: Path = typer.Option(..., "-o", "--out", help="Output folder (dem.tif, cloud.las, merge.json)."),
    force: bool = typer.Option(False, help="Replace OUT if it exists."),
    json_out: bool = typer.Option(
        False, "--json", help="Print the key figures of merge.json as one JSON object on stdout."
    ),
) -> None:
    """Join station surveys in site coordinates into one DEM and cloud, co-registered on their overlaps."""
    from ..merge import run

    r = run(surveys, out, force=force)
    emit(r.key_figures(), json_out, f"merge {out} (corrections dx, dy, dz; residuals median, std)")
