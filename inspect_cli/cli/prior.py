"""`inspect prior SITE`: the LiDAR elevation map (paper section V) as a DEM with per-cell sigma."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import ParameterError
from ._common import app, as_flags, cli_errors, emit, library_words_as_flags

FLAG_OF_FIELD = {
    "cell_size_m": "--cell",
    "Q_u_m2": "--q-u",
    "Q_w_m2_per_s": "--q-w",
    "C_per_m2": "--c",
    "window_s": "--window",
    "gate": "--gate",
    "gate_inflate": "--gate-inflate",
    "roi": "--roi",
    "range_sigma_m": "--range-sigma",
    "fill": "--fill",
    "fill_slope": "--fill-slope",
    "despike_m": "--despike",
    "min_count": "--min-count",
    "body_margin_m": "--body-margin",
    "min_range_m": "--min-range",
}
"""The flag of every PriorConfig field."""


@app.command()
@cli_errors
def prior(
    site: Path = typer.Argument(..., help="Site folder (site.yaml, survey/lidar/scans.csv)."),
    rig: Path | None = typer.Option(None, "--rig", help="Calibrated rig.yaml (default: SITE/rig.yaml)."),
    out: Path = typer.Option(
        Path("prior.tif"), "-o", "--out", help=".tif (also writes .npz beside it) or .npz."
    ),
    cell: float = typer.Option(0.10, "--cell", help="Cell edge, m."),
    window: float = typer.Option(0.2, "--window", help="Fusion time window, s (the paper's 5 Hz map)."),
    gate: float = typer.Option(3.0, "--gate", help="Outlier gate, in sigmas of cell + point."),
    q_u: float = typer.Option(0.0025, "--q-u", help="Q_u of eq. (1): variance after a bucket reset, m2."),
    q_w: float = typer.Option(1e-6, "--q-w", help="Q_w of eq. (1): drift of untouched cells, m2/s."),
    c: float = typer.Option(
        1000.0, "--c", help="C of eq. (2): variance growth with distance to the cell centre, 1/m2."
    ),
    roi: str | None = typer.Option(
        None, "--roi", help="xmin,xmax,ymin,ymax in the vehicle frame, m (default: site.yaml roi_vehicle_m)."
    ),
    range_sigma: float | None = typer.Option(
        None, "--range-sigma", help="Override the LiDARs' range noise, m."
    ),
    body_margin: float = typer.Option(
        0.2, "--body-margin", help="Padding of the body boxes, m (range noise on the body, arm IMU errors)."
    ),
    fill: str = typer.Option("linear", "--fill", help="Gap filling for seeding: linear | none."),
    fill_slope: float = typer.Option(
        0.5, "--fill-slope", help="Sigma growth of a filled cell per m of distance to data, m/m."
    ),
    gate_inflate: float = typer.Option(
        1.0, "--gate-inflate", help="Variance growth of a cell per point gated out below it (1 = doubles)."
    ),
    despike: str = typer.Option(
        "0.3", "--despike", help="Clear cells this far above their 5x5 neighbours' median, m, or 'none'."
    ),
    min_count: int = typer.Option(2, "--min-count", help="Clear cells fused from fewer points than this."),
    min_range: float = typer.Option(
        0.3, "--min-range", help="Drop returns closer than this to the sensor (no-return zeros), m."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as one JSON object on stdout."),
) -> None:
    """Fuse the site's LiDAR scans into a 2.5D elevation map: bands elevation, sigma, count, filled."""
    from ..prior import PriorConfig, run
    from ..rig import load_rig
    from ..site import load_site

    s = load_site(site)
    opts = dict(cell_size_m=cell, Q_u_m2=q_u, Q_w_m2_per_s=q_w, C_per_m2=c, window_s=window, gate=gate)
    opts |= dict(range_sigma_m=range_sigma, fill=fill, body_margin_m=body_margin, fill_slope=fill_slope)
    opts |= dict(gate_inflate=gate_inflate, min_count=min_count, min_range_m=min_range)
    cfg = PriorConfig(**opts, roi=parse_roi(roi), despike_m=parse_despike(despike))
    with library_words_as_flags({**FLAG_OF_FIELD, "out_path": "-o"}):
        r = run(s, load_rig(rig or s.rig_path), cfg, out)
    summary = r.summary()
    summary["warnings"] = [as_flags(w, FLAG_OF_FIELD) for w in summary["warnings"]]
    emit(summary, as_json, f"prior {out}")


def parse_roi(text: str | None) -> tuple[float, float, float, float] | None:
    """``--roi "xmin,xmax,ymin,ymax"`` (metres, vehicle frame) to a tuple; None stays None."""
    if text is None or not str(text).strip():
        return None
    try:
        v = tuple(float(p) for p in str(text).split(","))
    except ValueError as err:
        raise ParameterError(f"--roi {text!r}: expected four numbers xmin,xmax,ymin,ymax", "roi") from err
    if len(v) != 4 or not (v[0] < v[1] and v[2] < v[3]):
        raise ParameterError(f"--roi {text!r}: expected xmin,xmax,ymin,ymax with min < max", "roi")
    return v


def parse_despike(text: str | float | None) -> float | None:
    """``--despike``: metres, or ``none`` (also an empty value) to keep every cell."""
    if text is None or str(text).strip().lower() in ("", "none"):
        return None
    try:
        return float(text)
    except ValueError as err:
        raise ParameterError(f"--despike {text!r}: expected metres (e.g. 0.3) or none", "despike_m") from err
