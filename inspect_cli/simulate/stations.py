"""A job of stations along one cut: OUT/site.yaml (``kind: job``) over OUT/station-01 ... station-NN.

One machine (one true rig, one antenna mount) surveys one landscape from several stands. The landscape
is drawn once, longer than a site along the first station's +y (``scenes.make_terrain``'s
``length_m``); station k's vehicle stands ``k * step_m`` along that axis, so its terrain, texture and
design are the same functions of the landscape seen from there, and the ground two stations share
is the same ground, cell for cell. Each station is a complete site folder (site_folder.write_site) with its
own seed stream for the sensors' noise, ``default_rng([seed, STATION_STREAM, k])``, and its own GNSS
stream ``default_rng([seed, GEOREF_STREAM, k])`` (station-01's is the plain site's); its true placement
is the first one moved along the cut, and its site.yaml placement error is drawn on its own.
Calibration captures are written into station-01 only. The job's design and truth DEMs cover the
whole cut, in site coordinates (OUT/design/design.xml, OUT/truth/asbuilt.tif, design.tif).

The layout is the ingest's (inspect_cli/ingest/write.py ``write_job``, docs/formats.md "Job folders").
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from .. import __version__
from ..errors import ParameterError
from ..io.atomic import atomic_dir
from ..io.dem import Dem, Grid, grid_mesh, write_dem
from ..rig import atomic_write_text
from ..site import SITE_SCHEMA_VERSION
from . import site_coords
from .config import GeorefConfig, SimConfig
from .scenes import design_height
from .site_folder import SimResult, StationView, make_world, write_site

log = logging.getLogger(__name__)

STATION_STREAM = 15
"""Second word of a station's sensor-noise seed (issue 15): ``default_rng([seed, STATION_STREAM, k])``."""

DEFAULT_STEP_M = 8.0
"""Stations stand this far apart along the cut. A tiny station's survey covers about 3 m x 11 m (x 3.5-6.3 m,
y -5.5-5.6 m of the 6 m x 13 m ROI), of which its neighbour's covers 18 % (3.6 m2); the ROIs overlap by
5 m, 38 % (docs/simulate.md, "A job of stations")."""

MAX_STATIONS = 99
"""station-NN names have two digits."""


@dataclass(frozen=True)
class JobSimResult:
    """What ``simulate_job`` wrote."""

    root: Path
    stations: tuple[SimResult, ...]
    """Each station's SimResult (``root`` its folder)."""
    step_m: float
    """Distance between neighbouring stations along the cut, m."""
    roi_overlap_fraction: float
    """Share of a station's ROI that its neighbour's ROI covers too."""
    seconds: float


def station_name(k: int) -> str:
    """``station-01`` for k = 0."""
    return f"station-{k + 1:02d}"


def roi_overlap_fraction(roi: tuple[float, float, float, float], step_m: float) -> float:
    """Share of an ROI (xmin, xmax, ymin, ymax) that the same ROI moved ``step_m`` along y covers."""
    width = roi[3] - roi[2]
    return max(0.0, width - abs(step_m)) / width


def station_georef(geo: GeorefConfig, first: site_coords.SitePlacement, offset_m: float) -> GeorefConfig:
    """``geo`` with the site origin of a vehicle standing ``offset_m`` along the first station's +y."""
    T = first.T_site_vehicle
    origin = T[:3, 3] + first.units_per_m * T[:3, :3] @ np.array([0.0, offset_m, 0.0])
    return replace(geo, site_origin=(*map(float, origin), geo.site_origin[3]))


def _check(n: int, step_m: float, cfg: SimConfig, geo: GeorefConfig | None) -> None:
    if geo is None:
        raise ParameterError(
            "stations need GeorefConfig.crs and GeorefConfig.site_origin: they are merged in site coordinates",
            parameter="crs",
        )
    if not 1 <= n <= MAX_STATIONS:
        raise ParameterError(f"`n_stations` must be 1 to {MAX_STATIONS}, got {n}", parameter="n_stations")
    cells = step_m / cfg.terrain_cell_m
    if not (step_m > 0 and abs(cells - round(cells)) < 1e-9):
        raise ParameterError(
            f"`step_m` must be > 0 and a whole number of {cfg.terrain_cell_m} m terrain cells, got {step_m}",
            parameter="step_m",
        )


def simulate_job(
    out: str | Path,
    cfg: SimConfig,
    n_stations: int,
    georef: GeorefConfig | None,
    step_m: float = DEFAULT_STEP_M,
    force: bool = False,
) -> JobSimResult:
    """Simulate ``n_stations`` stations ``step_m`` apart along one cut into the job folder ``out``.

    Written atomically. ``georef`` places station-01 (its ``site_origin``); the others stand along its
    vehicle's +y axis.

    Raises
    ------
    ParameterError
        No ``georef``, a station count outside 1..99, a step that is not a positive whole number of
        terrain cells, or ``out`` exists without ``force``.
    """
    t0 = time.perf_counter()
    out = Path(out)
    _check(n_stations, step_m, cfg, georef)
    if out.exists() and not force:
        raise ParameterError(
            f"output folder exists: {out} (pass `force=True` to replace it)", parameter="force"
        )
    step_m = round(step_m / cfg.terrain_cell_m) * cfg.terrain_cell_m
    length_m = step_m * (n_stations - 1)
    world = make_world(cfg, np.random.default_rng(cfg.seed), length_m)
    first_rng = np.random.default_rng([cfg.seed, site_coords.GEOREF_STREAM])
    first = site_coords.draw_placement(georef, first_rng)
    names = [station_name(k) for k in range(n_stations)]
    results = []
    with atomic_dir(out, force=force) as root:
        for k, name in enumerate(names):
            offset = k * step_m
            view = StationView(name, offset, k)
            if k == 0:
                geo_k, geo_rng, placement = georef, first_rng, first
            else:
                geo_k = station_georef(georef, first, offset)
                geo_rng = np.random.default_rng([cfg.seed, site_coords.GEOREF_STREAM, k])
                # One machine: the antenna mount is station-01's (its draws are spent all the same).
                placement = replace(
                    site_coords.draw_placement(geo_k, geo_rng),
                    T_cabin_gnss=first.T_cabin_gnss,
                    T_cabin_gnss_nominal=first.T_cabin_gnss_nominal,
                )
            rng = np.random.default_rng([cfg.seed, STATION_STREAM, k])
            (root / name).mkdir()
            cfg_k = cfg if k == 0 else replace(cfg, calibration=False)
            t = time.perf_counter()
            r = write_site(root / name, cfg_k, world, rng, geo_k, placement, geo_rng, view)
            results.append(replace(r, root=out / name, seconds=time.perf_counter() - t))
            log.info("simulated %s (%d of %d)", name, k + 1, n_stations)
        _write_job_truth(root, cfg, world.terrain, first, length_m)
        overlap = roi_overlap_fraction(world.terrain.roi, step_m) if n_stations > 1 else 0.0
        meta = {
            "schema_version": SITE_SCHEMA_VERSION,
            "kind": "job",
            "name": f"{cfg.scene}-{cfg.preset}-seed{cfg.seed}-{n_stations}-stations",
            "crs": first.crs.text,
            "design": "design/design.xml",
            "stations": names,
            "simulated": {
                "generator": f"inspect {__version__}",
                "stations": n_stations,
                "step_m": step_m,
                "along": "station-01's vehicle +y axis",
                "roi_overlap_fraction": overlap,
                **{k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
                "georef": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(georef).items()},
            },
        }
        atomic_write_text(
            root / "site.yaml",
            "# inspect job (stations), see docs/formats.md\n" + yaml.safe_dump(meta, sort_keys=False),
        )
    secs = time.perf_counter() - t0
    log.info("simulated a job of %d stations in %s in %.1f s", n_stations, out, secs)
    return JobSimResult(out, tuple(results), step_m, overlap, secs)


def _write_job_truth(root: Path, cfg: SimConfig, terrain, first: site_coords.SitePlacement, length_m: float):
    """The whole cut's design (LandXML) and truth DEMs, in site coordinates through station-01's placement."""
    (root / "design").mkdir()
    (root / "truth").mkdir()
    dcell = 0.1 if cfg.preset == "standard" else 0.25
    dgrid = Grid.covering(1.0, 11.0, -8.0, 8.0 + length_m, dcell)
    DX, DY = dgrid.centers()
    dV, dF = grid_mesh(dgrid, design_height(cfg.scene, DX, DY))
    site_coords.write_design(root / "design" / "design.xml", f"{cfg.scene}-design", dV, dF, first)
    for name, z in (("asbuilt", terrain.asbuilt_m), ("design", terrain.design_m)):
        dem = Dem(terrain.grid, {"elevation": z}, tags={"scene": cfg.scene})
        write_dem(root / "truth" / f"{name}.tif", site_coords.site_dem(dem, first))
