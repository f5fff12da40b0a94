"""`inspect ingest BAG...` (ROS 1 / ROS 2 / MCAP recordings into a site folder) and `inspect export-bag SITE`."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import typer
from rich.table import Table

from ..errors import ParameterError
from ..jsonutil import to_jsonable
from ._common import app, cli_errors, emit, err_console, log


def _pairs(values: list[str] | None, flag: str) -> dict[str, str]:
    out = {}
    for v in values or []:
        name, sep, rest = v.partition("=")
        if not sep or not name.strip() or not rest.strip():
            raise ParameterError(f"{flag} {v!r}: expected NAME=VALUE")
        out[name.strip()] = rest.strip()
    return out


def _overrides(**o) -> dict:
    """The options as ingest config keys (docs/formats.md), only those given."""
    d: dict = {}
    if o["image"]:
        d["images"] = _pairs(o["image"], "--image")
    if o["lidar"]:
        d["lidars"] = _pairs(o["lidar"], "--lidar")
    joints: dict = {k: {"name": v} for k, v in _pairs(o["joint"], "--joint").items()}
    bad = sorted(set(joints) - {"swing", "boom", "stick", "bucket"})
    if bad:
        raise ParameterError(f"--joint {', '.join(bad)}: the roles are swing, boom, stick, bucket")
    if o["joints"]:
        joints["topic"] = o["joints"]
    if joints:
        d["joints"] = joints
    gnss = {k: v for k, v in (("topic", o["gnss"]), ("heading", o["heading"])) if v}
    if gnss:
        d["gnss"] = gnss
    if o["odom"]:
        d["odometry"] = o["odom"]
    if o["crs"]:
        d["crs"] = o["crs"]
    if o["roi"]:
        try:
            d["roi_vehicle_m"] = [float(v) for v in o["roi"].split(",")]
        except ValueError as err:
            raise ParameterError(f"--roi {o['roi']!r}: expected XMIN,XMAX,YMIN,YMAX in metres") from err
    if o["design"]:
        d["design"] = str(o["design"])
    t = {k: v for k, v in (("start_s", o["start"]), ("end_s", o["end"])) if v is not None}
    if o["stereo_tolerance_ms"] is not None:
        t["stereo_tolerance_s"] = o["stereo_tolerance_ms"] / 1e3
    if t:
        d["time"] = t
    return d


def _print_listing(d: dict, as_json: bool) -> None:
    """--list: JSON on stdout with --json, and a table of the topics on stderr."""
    if as_json:
        sys.stdout.write(json.dumps(to_jsonable(d)) + "\n")
    if log.getEffectiveLevel() > logging.WARNING:
        return
    t = Table(
        title=f"{', '.join(d['files'])}: {d['messages']} messages over {d['duration_s']:.3f} s",
        title_justify="left",
    )
    for c in ("topic", "type", "count", "rate_hz", "first_s", "last_s"):
        t.add_column(c, justify="left" if c in ("topic", "type") else "right", overflow="fold")
    for tp in d["topics"]:
        t.add_row(
            *(
                str(tp[c]) if tp[c] is not None else "-"
                for c in ("topic", "type", "count", "rate_hz", "first_s", "last_s")
            )
        )
    err_console.print(t)


@app.command()
@cli_errors
def ingest(
    bags: list[Path] = typer.Argument(
        ..., help="ROS 1 .bag file(s) of one recording, a ROS 2 bag folder, .mcap or .db3."
    ),
    out: Path | None = typer.Option(
        None, "-o", "--out", help="Site folder to create (a job folder with several stations)."
    ),
    rig: Path | None = typer.Option(None, "--rig", help="rig.yaml of the machine (copied into the site)."),
    config: Path | None = typer.Option(
        None, "--config", help="Ingest config YAML (docs/formats.md); options override it."
    ),
    image: list[str] | None = typer.Option(
        None, "--image", help="NAME=TOPIC, NAME left or right (repeatable)."
    ),
    lidar: list[str] | None = typer.Option(
        None, "--lidar", help="NAME=TOPIC, NAME a rig LiDAR (repeatable)."
    ),
    joints: str | None = typer.Option(None, "--joints", help="sensor_msgs/JointState topic."),
    joint: list[str] | None = typer.Option(
        None, "--joint", help="ROLE=JOINT_NAME, ROLE swing|boom|stick|bucket."
    ),
    gnss: str | None = typer.Option(None, "--gnss", help="sensor_msgs/NavSatFix topic."),
    heading: str | None = typer.Option(None, "--heading", help="sensor_msgs/Imu topic giving the heading."),
    odom: str | None = typer.Option(None, "--odom", help="nav_msgs/Odometry topic of the tracks."),
    crs: str | None = typer.Option(None, "--crs", help="Projected CRS of the GNSS outputs, e.g. EPSG:32632."),
    roi: str | None = typer.Option(None, "--roi", help="XMIN,XMAX,YMIN,YMAX in the vehicle frame, m."),
    design: Path | None = typer.Option(None, "--design", help="Design file copied to design/."),
    stereo_tolerance_ms: float | None = typer.Option(
        None, "--stereo-tolerance-ms", help="Left-right stamp tolerance, ms (default 5)."
    ),
    start: float | None = typer.Option(
        None, "--start", help="Skip messages before this, s since the recording's start."
    ),
    end: float | None = typer.Option(
        None, "--end", help="Skip messages from this on, s since the recording's start."
    ),
    list_: bool = typer.Option(
        False, "--list", help="Only list the topics: types, counts, rates, time span."
    ),
    force: bool = typer.Option(False, "--force", help="Replace OUT if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as one JSON object on stdout."),
) -> None:
    """Turn a ROS recording into a site folder: stereo frames, LiDAR scans, joint readings, GNSS."""
    from ..ingest.bag import list_topics
    from ..ingest.config import config_from, load_config_file, merge
    from ..ingest.run import run

    if list_:
        return _print_listing(list_topics(bags).summary(), as_json)
    if out is None or rig is None:
        raise ParameterError("ingest needs -o SITE and --rig RIG (or --list to see the topics)")
    over = _overrides(
        image=image,
        lidar=lidar,
        joints=joints,
        joint=joint,
        gnss=gnss,
        heading=heading,
        odom=odom,
        crs=crs,
        roi=roi,
        design=design,
        start=start,
        end=end,
        stereo_tolerance_ms=stereo_tolerance_ms,
    )
    cfg = config_from(merge(load_config_file(config) if config else {}, over), str(config or "options"))
    emit(run(bags, out, rig, cfg, force=force).summary(), as_json, f"ingest {out}")


@app.command("export-bag")
@cli_errors
def export_bag(
    site: Path = typer.Argument(..., help="Site folder to write as a recording."),
    out: Path = typer.Option(
        ..., "-o", "--out", help="Recording to create: a ROS 2 bag folder (mcap) or a .bag file (ros1)."
    ),
    fmt: str = typer.Option(
        "mcap", "--format", help="mcap (ROS 2 bag, MCAP storage) | ros1 | sqlite3 (ROS 2 bag, .db3)."
    ),
    config_out: Path | None = typer.Option(
        None, "--config-out", help="Also write the ingest config that reads it back."
    ),
    force: bool = typer.Option(False, "--force", help="Replace OUT if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as one JSON object on stdout."),
) -> None:
    """Write a site as a recorder would: PNG CompressedImages, JointState at 50 Hz, PointCloud2 per scan, GNSS."""
    from ..ingest.export import export_bag as export
    from ..ingest.export import write_ingest_config

    r = export(site, out, fmt, force=force)
    if config_out is not None:
        write_ingest_config(config_out, r.ingest_config)
        err_console.print(f"ingest config: {config_out}")
    emit(r.summary(), as_json, f"export-bag {out}")
