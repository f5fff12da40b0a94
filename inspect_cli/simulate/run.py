"""`inspect simulate`: a synthetic excavation site with ground truth, rendered by ray casting.

``simulate`` writes one site folder (simulate/site_folder.py: what is in it), atomically; a job of
stations over one landscape is simulate/stations.py's ``simulate_job``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from ..io.atomic import atomic_dir
from . import site_coords
from .config import PRESETS, GeorefConfig, SimConfig, config_for, georef_for, sensor_rig
from .site_folder import SimResult, make_world, write_site

log = logging.getLogger(__name__)


def simulate(
    out: str | Path, cfg: SimConfig, force: bool = False, georef: GeorefConfig | None = None
) -> SimResult:
    """Simulate a site into folder ``out`` (written atomically: a failure leaves nothing behind).

    ``georef`` (see ``georef_for``) places the site in a CRS; None keeps it in the vehicle frame.
    """
    t0 = time.perf_counter()
    out = Path(out)
    if out.exists() and not force:
        raise ParameterError(
            f"output folder exists: {out} (pass `force=True` to replace it)", parameter="force"
        )
    placement = geo_rng = None
    if georef is not None:
        geo_rng = np.random.default_rng([cfg.seed, site_coords.GEOREF_STREAM])
        placement = site_coords.draw_placement(georef, geo_rng)
    rng = np.random.default_rng(cfg.seed)
    world = make_world(cfg, rng)
    with atomic_dir(out, force=force) as root:
        written = write_site(root, cfg, world, rng, georef, placement, geo_rng)
    secs = time.perf_counter() - t0
    log.info("simulated %s in %.1f s", out, secs)
    return replace(written, root=out, seconds=secs)


__all__ = [
    "PRESETS",
    "GeorefConfig",
    "SimConfig",
    "SimResult",
    "config_for",
    "georef_for",
    "sensor_rig",
    "simulate",
]
