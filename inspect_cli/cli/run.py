"""`inspect run SITE -o OUT`: every stage on a real site; `inspect demo`: the same on a simulated tiny site."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import app, cli_errors, columns_need_their_file, emit, err_console


def _emit(r, as_json: bool, title: str, fail_on: str | None = None) -> None:
    """The key figures (--json and the table), the verdict block, and the exit code ``--fail-on`` asks for."""
    from ..report.terminal import exit_code
    from .report import print_verdict

    verdict = {"verdict": r.report.verdict} if r.report is not None else {}
    emit(
        {"out": str(r.out_dir), **{f"{k}_s": v for k, v in r.seconds.items()}, **r.outputs, **verdict},
        as_json,
        title,
    )
    if r.report is None:
        err_console.print(f"[bold green]done:[/] {r.out_dir} (no design: no report)")
        return
    print_verdict(r.report)
    code = exit_code(r.report.verdict, fail_on)
    if code:
        raise typer.Exit(code)


def _fail_on(value: str | None) -> str | None:
    from ..report.terminal import FAIL_ON

    if value is not None and value not in FAIL_ON:
        raise typer.BadParameter(f"expected one of {', '.join(FAIL_ON)}")
    return value


@app.command("run")
@cli_errors
def run_site(
    site: Path = typer.Argument(..., help="Site folder (site.yaml, survey/, calibration/ when no --rig)."),
    out: Path = typer.Option(
        ..., "-o", "--out", help="Output folder: rig.yaml, prior.tif, survey/, report/."
    ),
    rig: Path | None = typer.Option(
        None, "--rig", help="Calibrated rig.yaml (default: calibrate from SITE)."
    ),
    design: str | None = typer.Option(
        None,
        "--design",
        help="Design surface: LandXML, DEM or plane: spec (default: SITE/design/design.xml).",
    ),
    force: bool = typer.Option(False, "--force", help="Replace OUT if it exists."),
    fail_on: str | None = typer.Option(
        None,
        "--fail-on",
        callback=_fail_on,
        help="Exit 3 when the verdict is this or worse: fail | inconclusive.",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print key figures as one JSON object on stdout."),
    control: Path | None = typer.Option(
        None,
        "--control",
        help="Control points the survey's placement is adjusted to (as `inspect survey --control`).",
    ),
    control_columns: str | None = typer.Option(
        None, "--control-columns", help="Column order of a --control file without a header, e.g. PNEZD."
    ),
    checkpoints: Path | None = typer.Option(
        None,
        "--checkpoints",
        help="Independent check points for the report (as `inspect report --checkpoints`).",
    ),
    checkpoint_columns: str | None = typer.Option(
        None,
        "--checkpoint-columns",
        help="Column order of a --checkpoints file without a header, e.g. PNEZD.",
    ),
) -> None:
    """Inspect a site: calibrate (unless --rig), LiDAR prior, survey, report against the design."""
    from ..pipeline import run

    columns_need_their_file(control_columns, control, "--control-columns", "--control")
    columns_need_their_file(checkpoint_columns, checkpoints, "--checkpoint-columns", "--checkpoints")
    r = run(
        site, out, rig=rig, design=design, force=force, control=control, control_columns=control_columns,
        checkpoints=checkpoints, checkpoint_columns=checkpoint_columns,
    )  # fmt: skip
    _emit(r, as_json, "run", fail_on)


@app.command()
@cli_errors
def demo(
    out: Path = typer.Option(Path("demo-out"), "-o", "--out", help="Folder for everything the demo makes."),
    scene: str = typer.Option("smooth-slope", help="Scene to simulate."),
    seed: int = typer.Option(0, help="Random seed."),
    rig_kind: str = typer.Option(
        "standard", help="standard | one-lidar | stereo-only (no LiDAR: the design is the survey's prior)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print key figures as one JSON object on stdout."),
) -> None:
    """Simulate a tiny site (OUT/site) and inspect it (OUT/inspect), ending with the path of the report."""
    from ..pipeline import run_demo
    from .simulate import simulator_flags

    with simulator_flags():
        r = run_demo(out, scene, seed, rig_kind)
    _emit(r, as_json, "demo")
