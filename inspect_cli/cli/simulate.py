"""`inspect simulate` and `inspect demo`."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import app, cli_errors, emit


@app.command()
@cli_errors
def simulate(
    out: Path = typer.Argument(..., help="Site folder to create."),
    scene: str = typer.Option(
        "smooth-slope", help="smooth-slope | crater-slope | uneven-slope | flat | cut-45"
    ),
    preset: str = typer.Option("tiny", help="tiny (seconds, for tests) | standard (140 frames at 1280x720)"),
    seed: int = typer.Option(0, help="Random seed: the same seed gives the same site."),
    blur_fraction: float = typer.Option(0.0, help="Fraction of survey frames with motion blur."),
    dust_fraction: float = typer.Option(0.01, help="Fraction of LiDAR returns from dust."),
    force: bool = typer.Option(False, help="Replace OUT if it exists."),
    json_out: bool = typer.Option(False, "--json", help="Print key figures as one JSON object on stdout."),
) -> None:
    """Simulate a site with ground truth: rendered stereo sweep, LiDAR scans, calibration captures, design."""
    from ..simulate.run import config_for, simulate

    cfg = config_for(scene, preset, seed, blur_fraction=blur_fraction, dust_fraction=dust_fraction)
    r = simulate(out, cfg, force=force)
    emit(
        {
            "site": str(r.root),
            "frames": r.frames,
            "images": r.images,
            "lidar_points": r.lidar_points,
            "roi_area_m2": r.roi_area_m2,
            "seconds": round(r.seconds, 2),
        },
        json_out,
        "simulated site",
    )
