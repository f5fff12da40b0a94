"""`inspect survey` and `inspect evaluate`."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import InputDataError, ParameterError
from ._common import app, cli_errors, columns_need_their_file, emit, library_words_as_flags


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
    site: Path = typer.Argument(
        ..., help="Site folder (site.yaml, survey/frames.csv and images), or a job folder of stations."
    ),
    rig: Path = typer.Option(None, help="Calibrated rig.yaml (default: SITE/rig.yaml, each station's own)."),
    prior: Path = typer.Option(
        None,
        help="LiDAR prior DEM from `inspect prior` (any DEM with an elevation band), or without LiDAR a design "
        "(LandXML, mesh, plane:...) or a previous survey's dem.tif; a site only.",
    ),
    prior_kind: str = typer.Option(
        "auto",
        help="auto | measured | guess: a guess (the design, a previous survey) is surveyed coarse to fine; "
        "auto: measured only for `inspect prior`'s DEMs.",
    ),
    prior_dir: Path = typer.Option(
        None,
        help="A job: folder of one <station>.tif prior per station (default: made from each station's scans).",
    ),
    jobs: int = typer.Option(2, help="A job: stations surveyed at once, each in its own process."),
    scheduler: str = typer.Option(
        None,
        help="A job: Dask distributed scheduler (tcp://HOST:8786) whose workers survey the stations; they must "
        "see the job and OUT's folder at the same paths (docs/merge.md). Needs inspect-cli[cluster].",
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
    control: Path = typer.Option(
        None,
        help="Control points (a header x, y, z[, name, sigma] or easting, northing, elevation; docs/formats.md "
        "'Point files') in the survey's output frame: the placement is adjusted to them (docs/survey.md, "
        "'Control points'); a site only.",
    ),
    control_columns: str | None = typer.Option(
        None,
        "--control-columns",
        help="Column order of a --control file without a header: P name, E easting, N northing, Z height, "
        "S sigma (m), D description, e.g. PNEZD (Civil 3D) or PENZD.",
    ),
    control_max_offset: float = typer.Option(
        0.5,
        "--control-max-offset",
        help="Control points whose median offset from the survey exceeds this many metres are refused as a datum "
        "or unit mismatch; raise it for a placement known to be that far off (docs/survey.md).",
    ),
    force: bool = typer.Option(False, help="Replace OUT if it exists."),
    json_out: bool = typer.Option(
        False, "--json", help="Print survey.json's summary as one JSON object on stdout."
    ),
    refine_mount: bool | None = typer.Option(
        None,
        "--refine-mount/--no-refine-mount",
        help="Survey twice: the second time with T_boom_left moved by what the mount check's poses see, "
        "weighed against the rig (docs/mount_check.md); multi-view (each station of a job). Default: only in site "
        "coordinates with a rig whose camera x, y is at CAD (s2v's cabin LiDAR).",
        show_default=False,
    ),
) -> None:
    """Reconstruct the landscape from the swing sweep: affine KLT seeded by the prior, two-step BA, dense DEM.

    A job folder (site.yaml kind: job): every station surveyed, then merged into OUT (docs/merge.md)."""
    from ..errors import ControlPointError
    from ..job import is_job
    from ..survey.run import SurveyConfig, run

    opts = dict(method=method, ba=ba, ba_backend=ba_backend, cell_m=cell, frame_step_deg=frame_step)
    if not control_max_offset > 0:
        raise ParameterError(f"--control-max-offset {control_max_offset}: a positive number of metres")
    config = SurveyConfig(
        **opts, threads=threads, prior_kind=prior_kind, control_max_offset_m=control_max_offset
    )
    if not site.is_dir():
        raise InputDataError(
            f"site folder {site} does not exist" if not site.exists() else f"{site} is not a folder"
        )
    if refine_mount is True and method != "multi-view":
        raise ParameterError(
            "--refine-mount needs --method multi-view (one stereo pair has no motion to see the mount by)"
        )
    if is_job(site):
        if control is not None or control_columns is not None:
            raise ParameterError(
                f"{site} is a job of stations: --control adjusts one site's survey. Survey each station with "
                "the control points on its area (`inspect survey STATION --control FILE`) and join them with "
                "`inspect merge`"
            )
        return _survey_job(
            site, out, rig, prior, prior_dir, config, jobs, scheduler, force, json_out, refine_mount
        )
    if prior is None or prior_dir is not None or scheduler is not None:
        raise ParameterError(
            f"{site} is a site: give its prior with --prior (--prior-dir and --scheduler are for a job)"
        )
    columns_need_their_file(control_columns, control, "--control-columns", "--control")
    try:
        from ..io.control_points import read_control

        ctrl = read_control(control, columns=control_columns) if control is not None else None
        r = run(
            site,
            rig or site / "rig.yaml",
            prior,
            out,
            config,
            force=force,
            refine_mount=refine_mount,
            control=ctrl,
        )
    except ControlPointError as err:
        err.args = (f"--control: {err}",)
        raise
    emit({k: v for k, v in r.summary.items() if k != "config"}, json_out, "survey")


def _survey_job(
    site,
    out,
    rig,
    prior,
    prior_dir,
    config,
    jobs: int,
    scheduler,
    force: bool,
    json_out: bool,
    refine_mount=None,
) -> None:
    """`inspect survey JOB`: the stations surveyed and merged; the library's parameters named by their flags."""
    from ..survey.job import survey_job

    if prior is not None:
        raise ParameterError(
            f"{site} is a job of stations: give --prior-dir DIR (<station>.tif), not --prior"
        )
    with library_words_as_flags({"workers": "--jobs", "scheduler": "--scheduler"}):
        try:
            r = survey_job(
                site, out, rig, config, prior_dir=prior_dir, workers=jobs, force=force, scheduler=scheduler,
                refine_mount=refine_mount,
            )  # fmt: skip
        except ParameterError as err:
            if err.parameter == "scheduler":
                err.args = (f"--scheduler {scheduler}: {err}",)
            raise
    s = r.summary
    figures = {k: s[k] for k in ("crs", "surveyed", "failed", "seconds")}
    emit({"output": str(r.out_dir), **figures, "merge": s["merge"]}, json_out, f"survey of job {site}")


@app.command()
@cli_errors
def evaluate(
    out: Path = typer.Argument(..., help="`inspect survey` output folder, or a DEM file."),
    reference: Path = typer.Option(
        ...,
        help="Reference DEM (e.g. truth/asbuilt.tif) or a point file of checkpoints (a header naming x, y, z or easting, northing, elevation; docs/formats.md 'Point files').",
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
