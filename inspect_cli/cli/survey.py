"""`inspect survey` and `inspect evaluate`."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import app, cli_errors, emit


def _ba_backend(value: str) -> str:
    """``--ba-backend``, checked by the library (``BAConfig.backend``) before the survey starts."""
    from ..errors import ParameterError
    from ..survey.ba import BAConfig

    try:
        BAConfig(backend=value)
    except ParameterError as err:
        raise typer.BadParameter(str(err)) from None
    return value


@app.command()
@cli_errors
def survey(
    site: Path = typer.Argument(..., help="Site folder (site.yaml, survey/frames.csv and images)."),
    rig: Path = typer.Option(None, help="Calibrated rig.yaml (default: SITE/rig.yaml)."),
    prior: Path = typer.Option(
        ..., help="LiDAR prior DEM from `inspect prior` (any DEM with an elevation band)."
    ),
    out: Path = typer.Option(
        ..., "-o", "--out", help="Output folder (cloud.ply/.las, dem.tif, poses.csv, survey.json)."
    ),
    ba: str = typer.Option(
        "two-step", help="two-step (the paper's) | full (joint BA of poses and all points)."
    ),
    ba_backend: str = typer.Option(
        "numpy",
        callback=_ba_backend,
        help="Step-one solver of the bundle adjustment: numpy (default) | gtsam | pycolmap; docs/ba.md.",
    ),
    method: str = typer.Option(
        "multi-view", help="multi-view (the sweep) | single-view (one stereo pair, SGBM)."
    ),
    cell: float = typer.Option(0.05, help="DEM cell edge, m."),
    frame_step: float = typer.Option(
        6.0, help="Use a frame every this many degrees of swing (0: every frame); docs/survey.md."
    ),
    threads: int = typer.Option(
        2,
        help="Runs of keyframes tracked at once (the later in a forked process); 1: one process, one chain.",
    ),
    force: bool = typer.Option(False, help="Replace OUT if it exists."),
    json_out: bool = typer.Option(
        False, "--json", help="Print survey.json's summary as one JSON object on stdout."
    ),
) -> None:
    """Reconstruct the landscape from the swing sweep: affine KLT seeded by the prior, two-step BA, dense DEM."""
    from ..survey.run import SurveyConfig, run

    r = run(
        site,
        rig or site / "rig.yaml",
        prior,
        out,
        SurveyConfig(
            method=method,
            ba=ba,
            ba_backend=ba_backend,
            cell_m=cell,
            frame_step_deg=frame_step,
            threads=threads,
        ),
        force=force,
    )
    emit({k: v for k, v in r.summary.items() if k != "config"}, json_out, "survey")


@app.command()
@cli_errors
def evaluate(
    out: Path = typer.Argument(..., help="`inspect survey` output folder, or a DEM file."),
    reference: Path = typer.Option(
        ..., help="Reference DEM (e.g. truth/asbuilt.tif) or checkpoints CSV (x,y,z)."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the figures as one JSON object on stdout."),
) -> None:
    """Elevation error of a survey against a reference, as-is and after a best-fit rigid alignment."""
    import json
    import logging
    import sys

    from rich.table import Table

    from ..jsonutil import to_jsonable
    from ..survey.evaluate import evaluate as evaluate_survey
    from ..survey.evaluate import summary_rows
    from ._common import err_console, log

    result = evaluate_survey(out, reference)
    if json_out:
        sys.stdout.write(json.dumps(to_jsonable(result)) + "\n")
        sys.stdout.flush()
    if log.getEffectiveLevel() <= logging.WARNING:
        t = Table(title=f"{out} against {reference} (survey - reference)", title_justify="left")
        for name, justify in (("", "left"), ("as-is", "right"), ("aligned", "right")):
            t.add_column(name, justify=justify)
        for row in summary_rows(result):
            t.add_row(*row)
        err_console.print(t)
