"""`inspect simulate`: a synthetic site with ground truth (a vehicle-frame site, or one placed in a CRS)."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import app, cli_errors, emit, library_words_as_flags

FLAG_OF_PARAMETER = {
    "scene": "--scene",
    "preset": "--preset",
    "blur_fraction": "--blur-fraction",
    "dust_fraction": "--dust-fraction",
    "rig_kind": "--rig-kind",
    "crs": "--crs",
    "site_origin": "--site-origin",
    "tilt_deg": "--tilt",
    "placement_error": "--placement-error",
    "gnss_rate_hz": "--gnss-rate",
    "n_stations": "--stations",
    "step_m": "--station-step",
    "force": "--force",
}
"""The simulator's parameters (SimConfig / GeorefConfig fields, simulate() arguments) -> the flag of
`inspect simulate` that sets each (see ``_common.as_flags`` for how messages name them)."""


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
    rig_kind: str = typer.Option(
        "standard",
        help="standard (stereo pair, boom and cabin LiDARs) | one-lidar (no cabin LiDAR) | stereo-only "
        "(no LiDAR); the calibration captures its sensors can make.",
    ),
    force: bool = typer.Option(False, help="Replace OUT if it exists."),
    crs: str | None = typer.Option(
        None,
        help="Projected CRS of the site (EPSG:3006, EPSG:2229): design, truth and survey/gnss.csv in it.",
    ),
    site_origin: str | None = typer.Option(
        None,
        help="E,N,H,YAW_DEG: the vehicle origin in the CRS's units, its x axis's grid azimuth (with --crs).",
    ),
    placement_error: float | None = typer.Option(
        None,
        help="Scale on every placement error: site.yaml's placement, antenna mount, GNSS noise (default 1; 0: none).",
    ),
    tilt: str | None = typer.Option(
        None, help="ROLL,PITCH: the vehicle's true tilt in degrees (default level)."
    ),
    gnss_rate: float | None = typer.Option(
        None, help="GNSS fixes per second in survey/gnss.csv (default 10)."
    ),
    stations: int | None = typer.Option(
        None,
        help="Write a job of this many stations along one cut (OUT/site.yaml, OUT/station-01 ...; needs --crs).",
    ),
    station_step: float = typer.Option(
        8.0, help="Distance between stations along the vehicle's y axis, m (8: the surveys overlap ~18 %)."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print key figures as one JSON object on stdout."),
) -> None:
    """Simulate a site with ground truth: rendered stereo sweep, LiDAR scans, calibration captures, design."""
    from ..simulate.run import config_for, georef_for, simulate

    with simulator_flags():
        cfg = config_for(
            scene, preset, seed, blur_fraction=blur_fraction, dust_fraction=dust_fraction, rig_kind=rig_kind
        )
        geo = georef_for(crs, site_origin, tilt, placement_error, gnss_rate)
        if stations is not None:
            return _job(out, cfg, stations, geo, station_step, force, json_out)
        r = simulate(out, cfg, force=force, georef=geo)
    summary = {
        "site": str(r.root),
        "frames": r.frames,
        "images": r.images,
        "lidar_points": r.lidar_points,
        "roi_area_m2": r.roi_area_m2,
        "seconds": round(r.seconds, 2),
    }
    emit({**summary, **(r.georef or {})}, json_out, "simulated site")


def _job(out: Path, cfg, stations: int, geo, step_m: float, force: bool, json_out: bool) -> None:
    from ..simulate.stations import simulate_job

    r = simulate_job(out, cfg, stations, geo, step_m=step_m, force=force)
    summary = {
        "job": str(r.root),
        "stations": [str(s.root.name) for s in r.stations],
        "step_m": r.step_m,
        "roi_overlap_fraction": round(r.roi_overlap_fraction, 3),
        "images": sum(s.images for s in r.stations),
        "lidar_points": sum(s.lidar_points for s in r.stations),
        "seconds": round(r.seconds, 2),
    }
    emit(summary, json_out, "simulated job")


def simulator_flags():
    """Within: the simulator's errors and log lines name the flags of these commands, not its parameters."""
    return library_words_as_flags(FLAG_OF_PARAMETER)
